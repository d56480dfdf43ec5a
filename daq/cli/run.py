"""``daq run``: one trial, recorded to MCAP, then its summary."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.cli.choices import (
    ControllerName,
    Discretisation,
    DriverName,
    Pairing,
    PIForm,
    PlantAxes,
    PlantUnits,
)
from daq.cli.links import ble_driver_options
from daq.core.errors import ConfigError

if TYPE_CHECKING:
    from daq.core.samples import Subscriber
    from daq.trial.runner import RunReport
    from daq.trial.spec import Matrix, TrialSpec

log = logging.getLogger(__name__)

CONTROL = "Controller"
REFERENCE = "Reference"
LIMB = "Limb and loop"
OUTPUT = "Output"


# CLI parameters and the TrialSpec fields they set (for replays, which change only these).
SPEC_FIELDS = {
    "controller": "controller",
    "kp": "kp",
    "ki": "ki",
    "pi_form": "pi_form",
    "plant_units": "plant_units",
    "plant_axes": "plant_axes",
    "pairing": "pairing",
    "discretisation": "discretisation",
    "duration": "duration_s",
    "rate": "rate_hz",
    "label": "label",
}
SAFETY_FIELDS = {
    "max_duty": "input_limit",
    "thermal_window": "thermal_window_s",
    "thermal_max_duty": "thermal_max_mean_duty",
    "angle_limit": "angle_limit_deg",
}


REPLAY_OPTIONS = {
    *("driver", "replay_from", "out", "overwrite", "as_json", "quiet", "dry_run"),
    *("foxglove", "foxglove_port"),
}
"""What a replay takes besides the controller and safety settings it may change."""

OPTION_NAMES = {
    **{field: "--" + param.replace("_", "-") for param, field in SPEC_FIELDS.items()},
    **{field: "--" + param.replace("_", "-") for param, field in SAFETY_FIELDS.items()},
    "amplitude_deg": "--amplitude",
    "period_s": "--period",
    "step_on_s": "--step-on",
    "step_off_s": "--step-off",
    "step_window_start_s": "--step-window",
    "plant_matrix_deg": "--plant-matrix",
    "reference": "--traj",
    "seed": "--seed",
    "duration": "--duration",
    "rate": "--rate",
    "period": "--period",
    "amplitude": "--amplitude",
}
"""The settings' own names, as the options the user typed (for error messages)."""

_SETTING = re.compile(
    r"(?<![-\w])(?:safety limit )?("
    + "|".join(sorted(map(re.escape, OPTION_NAMES), key=len, reverse=True))
    + r")(?![-\w])"
)


def in_option_terms(message: str) -> str:
    """An error message with the settings' internal names (``input_limit``, ``duration_s``)
    replaced by the options the user typed (``--max-duty``, ``--duration``). Plain words
    (``rate``, ``duration``) are option names only where they start the message."""

    def option(match: re.Match[str]) -> str:
        name = match.group(1)
        plain = "_" not in name and name not in ("kp", "ki", "seed")
        if plain and match.start() != 0:
            return match.group(0)
        return OPTION_NAMES[name]

    return _SETTING.sub(option, message)


def given_on_command_line(ctx: typer.Context) -> set[str]:
    # By name: typer may carry its own copy of click's ParameterSource enum.
    explicit = {"COMMANDLINE", "ENVIRONMENT"}
    return {
        name
        for name in ctx.params
        if getattr(ctx.get_parameter_source(name), "name", None) in explicit
    }


def run(
    ctx: typer.Context,
    controller: Annotated[
        ControllerName,
        typer.Option("--controller", "-c", help="The control law.", rich_help_panel=CONTROL),
    ] = ControllerName.SVD_HANUS,
    kp: Annotated[
        float, typer.Option(help="Proportional gain K_P.", rich_help_panel=CONTROL)
    ] = 2.0,
    ki: Annotated[float, typer.Option(help="Integral gain K_I.", rich_help_panel=CONTROL)] = 1.5,
    pi_form: Annotated[
        PIForm,
        typer.Option(
            help="standard: K_P(1 + K_I/s), the paper's; parallel: K_P + K_I/s, the lab scripts'.",
            rich_help_panel=CONTROL,
        ),
    ] = PIForm.STANDARD,
    plant_units: Annotated[
        PlantUnits,
        typer.Option(
            help="Units of the gain matrix the controller inverts: si, lab-mm (1000x larger G), "
            "identified (--plant-matrix, or the simulated limb's own), or calibrated (the lab's "
            "controller model as fitted, daq model show); default: calibrated on sim, else si.",
            rich_help_panel=CONTROL,
        ),
    ] = PlantUnits.DEFAULT,
    plant_matrix: Annotated[
        str | None,
        typer.Option(
            help="identified: G in deg per unit duty as 'yaw_u1,yaw_u2;pitch_u1,pitch_u2'; "
            "default for sim: identified from its plant (daq model show).",
            rich_help_panel=CONTROL,
        ),
    ] = None,
    plant_axes: Annotated[
        PlantAxes,
        typer.Option(
            help="lab: yaw follows u1+u2 (as the limb does); paper: eq. 2's rows.",
            rich_help_panel=CONTROL,
        ),
    ] = PlantAxes.LAB,
    pairing: Annotated[
        Pairing,
        typer.Option(help="diag-pi: the inputs driving yaw,pitch.", rich_help_panel=CONTROL),
    ] = Pairing.U1_U2,
    discretisation: Annotated[
        Discretisation,
        typer.Option(help="python-control's c2d method.", rich_help_panel=CONTROL),
    ] = Discretisation.TUSTIN,
    traj: Annotated[
        str,
        typer.Option(
            "--traj",
            "-t",
            help="step, figure8, circle, paper, or a CSV file time_s,yaw_deg,pitch_deg.",
            rich_help_panel=REFERENCE,
        ),
    ] = "figure8",
    amplitude: Annotated[
        float | None,
        typer.Option(
            help="Degrees: step target (30), figure8/circle size (45), paper peak (90).",
            rich_help_panel=REFERENCE,
        ),
    ] = None,
    period: Annotated[
        float | None,
        typer.Option(
            help="Seconds: one loop of figure8/circle (20); the paper trajectory's length (60).",
            rich_help_panel=REFERENCE,
        ),
    ] = None,
    step_on: Annotated[
        float | None, typer.Option(help="Step on time, s (6.2).", rich_help_panel=REFERENCE)
    ] = None,
    step_off: Annotated[
        float | None, typer.Option(help="Step off time, s (16.8).", rich_help_panel=REFERENCE)
    ] = None,
    step_window: Annotated[
        float | None,
        typer.Option(
            help="Start of the step error's hold window, s (on + 0.2).", rich_help_panel=REFERENCE
        ),
    ] = None,
    duration: Annotated[
        float, typer.Option("--duration", "-d", help="Trial length, s.", rich_help_panel=LIMB)
    ] = 60.0,
    rate: Annotated[float, typer.Option(help="Loop rate, Hz.", rich_help_panel=LIMB)] = 100.0,
    driver: Annotated[
        DriverName,
        typer.Option(help="The limb: simulated, replayed or real.", rich_help_panel=LIMB),
    ] = DriverName.SIM,
    plant: Annotated[
        Path | None, typer.Option(help="sim: a plant parameter file (JSON).", rich_help_panel=LIMB)
    ] = None,
    plant_sample: Annotated[
        int | None,
        typer.Option(
            help="sim: draw plausible limb N from the plant's fitted uncertainty (0 = the fit).",
            rich_help_panel=LIMB,
        ),
    ] = None,
    fault: Annotated[
        list[str] | None,
        typer.Option(
            help="sim: a seeded fault, repeatable: stall@T, drop=P, delay-spike=R, dead-coil=C@T.",
            rich_help_panel=LIMB,
        ),
    ] = None,
    port: Annotated[
        str | None, typer.Option(help="serial: the port, e.g. /dev/ttyACM0.", rich_help_panel=LIMB)
    ] = None,
    baud: Annotated[
        int | None, typer.Option(help="serial: baud rate (115200).", rich_help_panel=LIMB)
    ] = None,
    address: Annotated[
        str | None, typer.Option(help="ble: the limb's address.", rich_help_panel=LIMB)
    ] = None,
    device_name: Annotated[
        str | None,
        typer.Option("--name", help="ble: the limb's advertised name.", rich_help_panel=LIMB),
    ] = None,
    replay_from: Annotated[
        Path | None,
        typer.Option("--from", help="replay: the recording to replay.", rich_help_panel=LIMB),
    ] = None,
    seed: Annotated[
        int, typer.Option(help="Seed for the simulated limb's noise.", rich_help_panel=LIMB)
    ] = 0,
    realtime: Annotated[
        bool,
        typer.Option(
            help="Run the simulated limb on the wall clock instead of flat out.",
            rich_help_panel=LIMB,
        ),
    ] = False,
    rt_priority: Annotated[
        bool,
        typer.Option(
            help="Real-time trials: run the loop under SCHED_FIFO pinned to one CPU "
            "(an error where the OS does not allow it).",
            rich_help_panel=LIMB,
        ),
    ] = False,
    max_duty: Annotated[
        float, typer.Option(help="Largest PWM duty sent.", rich_help_panel=LIMB)
    ] = 1.0,
    thermal_window: Annotated[
        float, typer.Option(help="Thermal budget: sliding window, s.", rich_help_panel=LIMB)
    ] = 20.0,
    thermal_max_duty: Annotated[
        float,
        typer.Option(
            help="Thermal budget: largest mean duty per coil over the window (1 = off).",
            rich_help_panel=LIMB,
        ),
    ] = 0.8,
    angle_limit: Annotated[
        float, typer.Option(help="Abort beyond this bend, degrees.", rich_help_panel=LIMB)
    ] = 150.0,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="A .mcap file, or a folder for a new one.",
            show_default="runs/",
            rich_help_panel=OUTPUT,
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option(help="Replace an existing --out file.", rich_help_panel=OUTPUT)
    ] = False,
    label: Annotated[
        str, typer.Option(help="A tag for the file name and the recording.", rich_help_panel=OUTPUT)
    ] = "",
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the summary as JSON.", rich_help_panel=OUTPUT)
    ] = False,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="No progress display.", rich_help_panel=OUTPUT)
    ] = False,
    dry_run: Annotated[
        bool,
        typer.Option(
            help="Check the settings and print the trial, touching nothing.", rich_help_panel=OUTPUT
        ),
    ] = False,
    foxglove: Annotated[
        bool,
        typer.Option(
            "--foxglove",
            help="Serve the trial live to the Foxglove app on localhost (needs foxglove-sdk).",
            rich_help_panel=OUTPUT,
        ),
    ] = False,
    foxglove_port: Annotated[
        int,
        typer.Option(
            help="--foxglove: the WebSocket port (0: any free one).", rich_help_panel=OUTPUT
        ),
    ] = 8765,  # daq.cli.foxglove_live.DEFAULT_PORT, not imported here: the CLI starts fast
) -> None:
    """Run one trial and record every tick to MCAP.

    Example: daq run --controller svd-hanus --traj figure8 --duration 60
    """
    if not foxglove and "foxglove_port" in given_on_command_line(ctx):
        raise ConfigError("--foxglove-port goes with --foxglove")
    try:
        if plant is not None and driver == DriverName.SIM:
            _check_plant(plant, plant_units, plant_matrix)
        spec = _spec(
            controller=controller.value,
            kp=kp,
            ki=ki,
            pi_form=pi_form.value,
            discretisation=discretisation.value,
            plant_units=plant_units.value,
            plant_axes=plant_axes.value,
            plant_matrix_deg=_plant_matrix(plant_units, plant_matrix, driver, plant),
            pairing=pairing.value,
            reference=traj,
            amplitude_deg=amplitude,
            period_s=period,
            step_on_s=step_on,
            step_off_s=step_off,
            step_window_start_s=step_window,
            duration_s=duration,
            rate_hz=rate,
            driver=driver.value,
            driver_options={
                "plant": str(plant) if plant else None,
                "plant_sample": plant_sample,
                "faults": list(fault) if fault else None,
                "port": port,
                "baudrate": baud,
                "address": address,
                "name": device_name,
                "recording": str(replay_from) if replay_from else None,
                **ble_driver_options(driver),  # DAQ_BLE_BACKEND, mapped at the edge
            },
            seed=seed,
            realtime=realtime,
            rt_priority=rt_priority,
            safety={
                "input_limit": max_duty,
                "angle_limit_deg": angle_limit,
                "thermal_window_s": thermal_window,
                "thermal_max_mean_duty": thermal_max_duty,
            },
            label=label,
        )
        if driver == DriverName.REPLAY:
            spec = _replay_of(spec, replay_from, ctx)
    except ConfigError as exc:
        raise ConfigError(in_option_terms(str(exc))) from None
    report = run_and_print(
        spec,
        out=out,
        overwrite=overwrite,
        as_json=as_json,
        quiet=quiet,
        dry_run=dry_run,
        foxglove_port=foxglove_port if foxglove else None,
    )
    if report is not None:
        report.raise_for_outcome()


def _spec(*, safety: dict[str, float], **settings: Any) -> TrialSpec:
    from daq.core.safety import SafetyLimits
    from daq.trial.spec import TrialSpec

    return TrialSpec(safety=SafetyLimits(**safety), **settings)


def _check_plant(plant: Path, units: PlantUnits, matrix_given: str | None) -> None:
    """A plant file whose limb barely bends is the file's fault, said as such (not as the
    controller's, which then cannot invert the gain matrix derived from it)."""
    from daq.sim.model import calibrated_matrix
    from daq.trial.spec import check_plant_bends, identified_plant_matrix

    if units in (PlantUnits.DEFAULT, PlantUnits.CALIBRATED):
        matrix = calibrated_matrix(plant)  # cached: the spec resolves the same one
    elif units == PlantUnits.IDENTIFIED and matrix_given is None:
        matrix = identified_plant_matrix(plant)
    else:
        return
    check_plant_bends(plant, matrix, name="--plant")


def _plant_matrix(
    units: PlantUnits, text: str | None, driver: DriverName, plant: Path | None
) -> Matrix | None:
    """The identified gain matrix: given as text, or identified from the simulated limb."""
    from daq.trial.spec import identified_plant_matrix, parse_plant_matrix

    if units != PlantUnits.IDENTIFIED:
        if text is not None:
            raise ConfigError("--plant-matrix goes with --plant-units identified")
        return None
    if text is not None:
        return parse_plant_matrix(text)
    if driver != DriverName.SIM:
        raise ConfigError(
            "--plant-units identified on a real limb needs --plant-matrix "
            "(e.g. from daq model show on a plant fitted to its logs)"
        )
    return identified_plant_matrix(plant)


def _replay_of(spec: TrialSpec, recording: Path | None, ctx: typer.Context) -> TrialSpec:
    """The recording's own spec, with only the options given on the command line changed."""
    from daq.trial.replay import replay_spec

    if recording is None:
        raise ConfigError("--driver replay needs the recording to replay: --from REC.mcap")
    given = given_on_command_line(ctx)
    cannot = sorted(given - set(SPEC_FIELDS) - set(SAFETY_FIELDS) - REPLAY_OPTIONS)
    if cannot:
        names = ", ".join("--" + name.replace("_", "-") for name in cannot)
        raise ConfigError(
            f"a replay follows the recording's reference and limb, so it cannot take {names}"
        )
    changes = {
        field: getattr(spec, field) for param, field in SPEC_FIELDS.items() if param in given
    }
    safety = {
        field: getattr(spec.safety, field)
        for param, field in SAFETY_FIELDS.items()
        if param in given
    }
    return replay_spec(recording, changes, safety=safety)


def run_and_print(
    spec: TrialSpec,
    *,
    out: Path | None,
    overwrite: bool = False,
    as_json: bool = False,
    quiet: bool = False,
    dry_run: bool = False,
    foxglove_port: int | None = None,
) -> RunReport | None:
    """Run a spec as ``daq run`` does and print its summary (the spec itself for a dry
    run, which returns None). ``foxglove_port``: also serve the trial live to Foxglove
    there. The caller decides what an unfinished trial means."""
    from daq.cli.console import stdout
    from daq.trial import runner

    try:
        path = runner.prepare(spec, out, overwrite=overwrite)
    except ConfigError as exc:  # the reference's settings, checked as it is built
        raise ConfigError(in_option_terms(str(exc))) from None
    if dry_run:
        for message in runner.spec_warnings(spec):
            log.warning(message)
        stdout.print_json(json.dumps(_as_run(spec)))
        return None
    # Only a trial that runs needs these (the report reads its recording back).
    from daq.analysis.report import jsonable
    from daq.cli.console import ProgressDisplay, summary_lines

    subscribers: list[Subscriber] = [] if quiet or as_json else [ProgressDisplay()]
    server = None
    if foxglove_port is not None:
        from daq.cli.foxglove_live import FoxgloveLive

        server = FoxgloveLive(foxglove_port)  # before the trial: a taken port is an error now
        log.info("Foxglove: open a Foxglove WebSocket connection to %s", server.url)
        subscribers.append(server)
    try:
        report = runner.execute(spec, path, overwrite=overwrite, subscribers=subscribers)
    finally:
        if server is not None:
            server.close()  # also if the trial never started (a limb that did not answer)
    if report.row:
        if as_json:
            print(json.dumps(jsonable(report.row)))
        else:
            print("\n".join(summary_lines(report.row)))
    return report


def _as_run(spec: TrialSpec) -> dict[str, Any]:
    """The spec as it will run: the reference's settings left unset show the values it
    takes for them (a figure eight's 45 deg and 20 s); None where one does not apply. A
    replay's are the recording's, as recorded."""
    settings = spec.to_dict()
    if spec.driver == "replay":
        return settings
    reference = spec.make_reference()
    window = getattr(reference, "window", None)
    return settings | {
        "amplitude_deg": getattr(reference, "amplitude_deg", None),
        "period_s": getattr(reference, "period_s", None),
        "step_on_s": getattr(reference, "on_s", None),
        "step_off_s": getattr(reference, "off_s", None),
        "step_window_start_s": window[0] if window is not None else None,
    }
