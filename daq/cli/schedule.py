"""``daq schedule``: run a list of trials from a TOML file, then report them together."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Annotated

import typer

from daq.cli.choices import DriverName
from daq.cli.links import ble_driver_options


def schedule(
    name: Annotated[
        str | None, typer.Argument(help="A schedule .toml file, or the name of a shipped one.")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", help="Folder for the recordings.", show_default="runs/<schedule>-<time>/"
        ),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option(help="Check every trial and list them; run nothing.")
    ] = False,
    keep_going: Annotated[
        bool, typer.Option(help="Run the remaining trials after one ends early.")
    ] = False,
    list_builtin: Annotated[
        bool, typer.Option("--list", help="List the shipped schedules.")
    ] = False,
    driver: Annotated[
        DriverName | None, typer.Option(help="Run every trial on this driver instead.")
    ] = None,
    port: Annotated[str | None, typer.Option(help="serial: the port.")] = None,
    address: Annotated[str | None, typer.Option(help="ble: the limb's address.")] = None,
    device_name: Annotated[str | None, typer.Option("--name", help="ble: the limb's name.")] = None,
    plant: Annotated[Path | None, typer.Option(help="sim: a plant parameter file.")] = None,
    rest: Annotated[
        float | None,
        typer.Option(
            help="Seconds between trials for the coils to cool.",
            # daq.schedule.HARDWARE_REST_S, not imported here: the CLI starts fast.
            show_default="30 on a real limb, 0 on the simulated one",
        ),
    ] = None,
) -> None:
    """Run every trial of a schedule in order (each checked before the first starts)."""
    from daq.console import ProgressDisplay, summary_lines
    from daq.report import render, report_frame
    from daq.schedule import builtin_schedules, load_schedule, run_schedule

    if list_builtin or name is None:
        for builtin, summary in builtin_schedules().items():
            print(f"{builtin:<20} {summary}")
        return
    overrides = {
        key: value
        for key, value in {
            "port": port,
            "address": address,
            "name": device_name,
            "plant": str(plant) if plant else None,
            **ble_driver_options(driver),  # DAQ_BLE_BACKEND, mapped at the edge
        }.items()
        if value is not None
    }
    plan = load_schedule(name, driver=driver.value if driver else None, driver_options=overrides)
    if dry_run:
        print(f"{plan.source}: {len(plan.trials)} trials, all valid")
        for number, spec in enumerate(plan.trials, start=1):
            period = f" period {spec.period_s:g} s" if spec.period_s else ""
            print(
                f"{number:>3}. {spec.label or '-':<14} {spec.controller:<10} "
                f"kp {spec.kp:<4g} ki {spec.ki:<4g} "
                f"{spec.reference}{period}, {spec.duration_s:g} s on {spec.driver}"
            )
        return
    folder = out or Path("runs") / f"{plan.name}-{dt.datetime.now():%Y%m%d-%H%M%S}"
    done = run_schedule(
        plan,
        folder,
        rest_s=rest,
        keep_going=keep_going,
        subscribers=lambda: [ProgressDisplay()],
        on_trial=lambda number, report: (
            print("\n".join(summary_lines(report.row))) if report.row else None
        ),
    )
    print(f"\n{folder}")
    print(render(report_frame([folder]), "table"))
    done.raise_for_failures()
