"""``daq schedule``: run a list of trials from a TOML file, then report them together."""

from __future__ import annotations

import datetime as dt
import math
import time
from pathlib import Path
from typing import Annotated

import typer

from daq.cli.links import ble_driver_options
from daq.errors import ConfigError, DaqError

HARDWARE_REST_S = 30.0
"""Between trials on a real limb: several of the coils' cooling time constants (1-5 s)."""


class ScheduleStoppedError(DaqError):
    """A trial of the schedule did not complete, so the rest were not run."""


def _rest(seconds: float) -> None:
    if seconds <= 0:
        return
    print(f"resting {seconds:g} s so the coils cool")
    try:
        time.sleep(seconds)
    except KeyboardInterrupt:
        raise ScheduleStoppedError("interrupted between trials; the coils were off") from None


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
        str | None, typer.Option(help="Run every trial on this driver instead.")
    ] = None,
    port: Annotated[str | None, typer.Option(help="serial: the port.")] = None,
    address: Annotated[str | None, typer.Option(help="ble: the limb's address.")] = None,
    device_name: Annotated[str | None, typer.Option("--name", help="ble: the limb's name.")] = None,
    plant: Annotated[Path | None, typer.Option(help="sim: a plant parameter file.")] = None,
    rest: Annotated[
        float | None,
        typer.Option(
            help="Seconds between trials for the coils to cool.",
            show_default=f"{HARDWARE_REST_S:g} on a real limb, 0 on the simulated one",
        ),
    ] = None,
) -> None:
    """Run every trial of a schedule in order (each checked before the first starts)."""
    from daq.cli.run import TrialEndedError, execute
    from daq.report import render, report_frame
    from daq.schedule import builtin_schedules, load_schedule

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
    if rest is not None and not (math.isfinite(rest) and rest >= 0):
        raise ConfigError(f"--rest must be a number of seconds >= 0, got {rest:g}")
    plan = load_schedule(name, driver=driver, driver_options=overrides)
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
    failures = []
    for number, spec in enumerate(plan.trials, start=1):
        if number > 1:
            _rest(rest if rest is not None else HARDWARE_REST_S if spec.uses_wall_clock else 0.0)
        print(f"\n[{number}/{len(plan.trials)}] {spec.label or spec.reference}")
        try:
            execute(spec, out=folder, quiet=False)
        except TrialEndedError as exc:
            failures.append(f"trial {number}: {exc}")
            if not keep_going:
                raise ScheduleStoppedError(
                    f"stopped after trial {number} of {len(plan.trials)}: {exc}"
                ) from None
    print(f"\n{folder}")
    print(render(report_frame([folder]), "table"))
    if failures:
        raise ScheduleStoppedError(f"{len(failures)} trial(s) ended early: {'; '.join(failures)}")
