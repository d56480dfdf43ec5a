"""``daq import`` and ``daq import-paper``: the lab's CSV logs as daq recordings."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from daq.core.errors import ConfigError

REFERENCE = "Reference"


def import_log(
    log: Annotated[Path, typer.Argument(help="The lab's log: host_time_s,yaw_deg,pitch_deg.")],
    commands: Annotated[
        Path | None,
        typer.Option(
            help="Command file time_s,yaw_deg,pitch_deg (each held until the next).",
            rich_help_panel=REFERENCE,
        ),
    ] = None,
    step_on: Annotated[
        float | None, typer.Option(help="Step on time, s.", rich_help_panel=REFERENCE)
    ] = None,
    step_off: Annotated[
        float | None, typer.Option(help="Step off time, s.", rich_help_panel=REFERENCE)
    ] = None,
    target: Annotated[
        float | None,
        typer.Option(help="Step target, degrees (both axes).", rich_help_panel=REFERENCE),
    ] = None,
    window: Annotated[
        float | None,
        typer.Option(
            help="Start of the step's hold window, s (on + 0.2).", rich_help_panel=REFERENCE
        ),
    ] = None,
    setpoints: Annotated[
        list[str] | None,
        typer.Option(
            "--setpoints",
            help="TIME:YAW,PITCH (s from the first row: degrees) in force from TIME, "
            "repeatable or ';'-separated; nan,nan where the reference is not known "
            "(e.g. 0:0,0;13.3:-30,-60;33:0,0).",
            rich_help_panel=REFERENCE,
        ),
    ] = None,
    kp: Annotated[
        float | None, typer.Option(help="K_P, if the file name does not say (05_1-5: 0.5).")
    ] = None,
    ki: Annotated[
        float | None, typer.Option(help="K_I, if the file name does not say (2_1-5: 1.5).")
    ] = None,
    period: Annotated[
        float | None,
        typer.Option(help="Trajectory duration, s, if the name does not say (slow: 120)."),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="A .mcap file or a folder.", show_default="runs/"),
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing recording.")] = False,
) -> None:
    """Import one of the lab's logs, with its reference, as a recording.

    Logging gaps and sensor freezes are found, recorded as events and left out of every
    metric (daq report says how much)."""
    from daq.core.references import Step
    from daq.trial.importer import ImportRequest
    from daq.trial.importer import import_log as run_import

    step_options = (step_on, step_off, target)
    step = None
    if any(option is not None for option in step_options):
        if any(option is None for option in step_options):
            raise ConfigError("step timing needs --step-on, --step-off and --target")
        assert step_on is not None and step_off is not None and target is not None
        step = Step(amplitude_deg=target, on_s=step_on, off_s=step_off, window_start_s=window)
    rows = None
    if setpoints:
        from daq.core.references import parse_setpoint

        texts = [part.strip() for given in setpoints for part in given.split(";") if part.strip()]
        rows = tuple(parse_setpoint(text, option="--setpoints") for text in texts)
    request = ImportRequest(
        log, commands=commands, step=step, kp=kp, ki=ki, period_s=period, setpoints=rows
    )
    print(run_import(request, _output(out, log), overwrite=overwrite))


def import_paper(
    paper_data: Annotated[
        Path | None,
        typer.Argument(
            help="The folder of the paper's logs (trajectories/ and steps/).",
            envvar="DAQ_PAPER_DATA",
            show_default="$DAQ_PAPER_DATA",
        ),
    ] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the recordings.")] = Path(
        "runs/paper"
    ),
    overwrite: Annotated[bool, typer.Option(help="Replace existing recordings.")] = False,
) -> None:
    """Import all of the paper's logs (six trajectories, two steps) with their references."""
    from daq.trial.importer import import_log as run_import
    from daq.trial.importer import paper_requests

    if paper_data is None:
        raise ConfigError(
            "give the folder of the paper's logs (trajectories/ and steps/), "
            "or set DAQ_PAPER_DATA to it"
        )
    requests = paper_requests(paper_data)
    for request in requests:
        request.resolved()  # every log's settings are known before anything is written
    for request in requests:
        print(run_import(request, out / f"{request.log.stem}.mcap", overwrite=overwrite))


def _output(out: Path | None, log: Path) -> Path:
    """``out`` if it names a ``.mcap`` file, else the log's own name in the folder ``out``:
    importing the same log twice is refused rather than numbered."""
    from daq.trial.spec import output_target

    target, is_file = output_target(out)
    return target if is_file else target / f"{log.stem}.mcap"
