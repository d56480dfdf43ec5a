"""``daq schedule``: run a list of trials from a TOML file, then report them together."""

from __future__ import annotations

import datetime as dt
import json
import logging
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.cli.choices import DriverName
from daq.cli.links import ble_driver_options

if TYPE_CHECKING:
    from daq.campaign.schedule import Schedule, ScheduleRun

log = logging.getLogger(__name__)


_NameOption = Annotated[
    str | None, typer.Argument(help="A schedule .toml file, or the name of a shipped one.")
]
_OutOption = Annotated[
    Path | None,
    typer.Option(
        "--out", "-o", help="Folder for the recordings.", show_default="runs/<schedule>-<time>/"
    ),
]
_DryRunOption = Annotated[bool, typer.Option(help="Check every trial and list them; run nothing.")]
_KeepGoingOption = Annotated[
    bool, typer.Option(help="Run the remaining trials after one ends early.")
]
_ResumeOption = Annotated[
    bool,
    typer.Option(
        help="Continue an interrupted campaign in --out (default: the newest one of this "
        "schedule under runs/): finished trials are not run again."
    ),
]
_RetryAbortedOption = Annotated[
    bool,
    typer.Option(help="With --resume: run again the trials a safety stop aborted."),
]
_JobsOption = Annotated[
    int | None,
    typer.Option(
        "--jobs",
        "-j",
        help="Run simulated trials in this many processes side by side.",
        show_default="one per CPU if every trial is simulated and no --rest, else 1",
        envvar="DAQ_JOBS",
    ),
]
_AsJsonOption = Annotated[
    bool, typer.Option("--json", help="With --dry-run: every run's settings as JSON.")
]
_ListBuiltinOption = Annotated[bool, typer.Option("--list", help="List the shipped schedules.")]
_ListKeysOption = Annotated[bool, typer.Option("--keys", help="List every key a schedule may set.")]
_DriverOption = Annotated[
    DriverName | None, typer.Option(help="Run every trial on this driver instead.")
]
_RestOption = Annotated[
    float | None,
    typer.Option(
        help="Seconds between trials for the coils to cool.",
        # daq.campaign.schedule.HARDWARE_REST_S, not imported here: the CLI starts fast.
        show_default="30 on a real limb, 0 on the simulated one",
    ),
]


def schedule(
    name: _NameOption = None,
    out: _OutOption = None,
    dry_run: _DryRunOption = False,
    keep_going: _KeepGoingOption = False,
    resume: _ResumeOption = False,
    retry_aborted: _RetryAbortedOption = False,
    jobs: _JobsOption = None,
    as_json: _AsJsonOption = False,
    list_builtin: _ListBuiltinOption = False,
    list_keys: _ListKeysOption = False,
    driver: _DriverOption = None,
    port: Annotated[str | None, typer.Option(help="serial: the port.")] = None,
    address: Annotated[str | None, typer.Option(help="ble: the limb's address.")] = None,
    device_name: Annotated[str | None, typer.Option("--name", help="ble: the limb's name.")] = None,
    plant: Annotated[Path | None, typer.Option(help="sim: a plant parameter file.")] = None,
    rest: _RestOption = None,
) -> None:
    """Run every trial of a schedule in order (each checked before the first starts)."""
    from daq.analysis.report import render, report_frame
    from daq.campaign.schedule import builtin_schedules, load_schedule, newest_campaign
    from daq.core.errors import ConfigError

    if list_keys:
        _print_keys()
        return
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
        _print_plan(plan, rest, as_json=as_json)
        return
    if as_json:
        raise ConfigError("--json goes with --dry-run (a run prints each trial's summary)")
    if retry_aborted and not resume:
        raise ConfigError("--retry-aborted goes with --resume")
    if resume and out is None:
        folder = newest_campaign(plan)
        log.info("resuming %s, the newest campaign of %s", folder, plan.name)
    else:
        folder = out or Path("runs") / f"{plan.name}-{dt.datetime.now():%Y%m%d-%H%M%S}"
    done = _run(plan, folder, rest, keep_going, resume, retry_aborted, jobs)
    print(f"\n{folder}")
    if done.recordings:
        table = report_frame(done.recordings)
        table["recording"] = [str(path.relative_to(folder)) for path in done.recordings]
        print(render(table, "table"))
    done.raise_for_failures()


def _print_keys() -> None:
    from daq.campaign.keys import schedule_keys

    keys = schedule_keys()
    width = max(len(key.name) for key in keys)
    kinds = max(len(key.type) for key in keys)
    defaults = max(len(key.default) for key in keys)
    for key in keys:
        print(f"{key.name:<{width}}  {key.type:<{kinds}}  {key.default:<{defaults}}  {key.meaning}")


def _run(
    plan: Schedule,
    folder: Path,
    rest: float | None,
    keep_going: bool,
    resume: bool,
    retry_aborted: bool,
    jobs: int | None,
) -> ScheduleRun:
    """The campaign run, each trial's summary printed as it ends."""
    from daq.campaign.schedule import run_schedule
    from daq.cli.console import ProgressDisplay, stderr, summary_lines
    from daq.cli.sweep import _Display

    # Trials in workers: a bar of how many are done, at a terminal (elsewhere each trial's
    # summary lines say it).
    display = _Display(quiet=not stderr.is_terminal, name="schedule")
    try:
        return run_schedule(
            plan,
            folder,
            rest_s=rest,
            keep_going=keep_going,
            resume=resume,
            retry_aborted=retry_aborted,
            jobs=jobs,
            subscribers=lambda: [ProgressDisplay()],
            on_progress=display.update,
            on_trial=lambda number, report: (
                print("\n".join(summary_lines(report.row))) if report.row else None
            ),
        )
    finally:
        display.stop()


def _print_plan(plan: Schedule, rest_s: float | None, *, as_json: bool) -> None:
    """Every run with the effective value of every setting (defaults resolved)."""
    from daq.campaign.schedule import effective_settings

    settings = [effective_settings(run, rest_s) for run in plan.runs]
    if as_json:
        print(json.dumps({"source": plan.source, "runs": settings}, indent=2))
        return
    print(f"{plan.source}: {len(plan.runs)} trials, all valid")
    for number, (run, values) in enumerate(zip(plan.runs, settings, strict=True), start=1):
        spec = run.spec
        period = f" period {spec.period_s:g} s" if spec.period_s else ""
        print(
            f"{number:>3}. {spec.label or '-':<14} {spec.controller:<10} "
            f"kp {spec.kp:<4g} ki {spec.ki:<4g} "
            f"{spec.reference}{period}, {spec.duration_s:g} s on {spec.driver}"
        )
        text = " ".join(f"{key}={_shown(value)}" for key, value in _flat(values).items())
        print(textwrap.fill(text, width=100, initial_indent=" " * 5, subsequent_indent=" " * 5))


def _flat(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Tables as dotted keys (``safety.input_limit``), as a schedule may write them."""
    flat: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, dict) and value:
            flat |= _flat(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _shown(value: Any) -> str:
    if value is None:
        return "-"  # does not apply to this trial
    if isinstance(value, str) and value and " " not in value:
        return value
    return json.dumps(value)
