"""``daq run``: one trial, recorded to MCAP, then its summary."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.errors import ConfigError, DaqError

if TYPE_CHECKING:
    from daq.trial import TrialSpec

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


REPLAY_OPTIONS = {"driver", "replay_from", "out", "overwrite", "as_json", "quiet", "dry_run"}
"""What a replay takes besides the controller and safety settings it may change."""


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
        str,
        typer.Option(
            "--controller",
            "-c",
            help="svd-hanus, svd-pi, diag-pi or open-loop.",
            rich_help_panel=CONTROL,
        ),
    ] = "svd-hanus",
    kp: Annotated[
        float, typer.Option(help="Proportional gain K_P.", rich_help_panel=CONTROL)
    ] = 2.0,
    ki: Annotated[float, typer.Option(help="Integral gain K_I.", rich_help_panel=CONTROL)] = 1.5,
    pi_form: Annotated[
        str,
        typer.Option(
            help="standard: K_P(1 + K_I/s), the paper's; parallel: K_P + K_I/s, the lab scripts'.",
            rich_help_panel=CONTROL,
        ),
    ] = "standard",
    plant_units: Annotated[
        str,
        typer.Option(
            help="Units of the gain matrix the controller inverts: si, lab-mm (1000x larger G), "
            "identified (--plant-matrix, or the simulated limb's own), or calibrated (the lab's "
            "controller model as fitted, daq model show); default: calibrated on sim, else si.",
            rich_help_panel=CONTROL,
        ),
    ] = "default",
    plant_matrix: Annotated[
        str | None,
        typer.Option(
            help="identified: G in deg per unit duty as 'yaw_u1,yaw_u2;pitch_u1,pitch_u2'; "
            "default for sim: identified from its plant (daq model show).",
            rich_help_panel=CONTROL,
        ),
    ] = None,
    plant_axes: Annotated[
        str,
        typer.Option(
            help="lab: yaw follows u1+u2 (as the limb does); paper: eq. 2's rows.",
            rich_help_panel=CONTROL,
        ),
    ] = "lab",
    pairing: Annotated[
        str,
        typer.Option(
            help="diag-pi: inputs driving yaw,pitch (u1,u2 or u2,u1).", rich_help_panel=CONTROL
        ),
    ] = "u1,u2",
    discretisation: Annotated[
        str,
        typer.Option(
            help="c2d method: tustin, zoh, euler or backward_diff.", rich_help_panel=CONTROL
        ),
    ] = "tustin",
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
        str, typer.Option(help="sim (default), replay, serial or ble.", rich_help_panel=LIMB)
    ] = "sim",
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
) -> None:
    """Run one trial and record every tick to MCAP.

    Example: daq run --controller svd-hanus --traj figure8 --duration 60
    """
    from daq.safety import SafetyLimits
    from daq.trial import TrialSpec

    matrix = _plant_matrix(plant_units, plant_matrix, driver, plant)
    spec = TrialSpec(
        controller=controller,
        kp=kp,
        ki=ki,
        pi_form=pi_form,
        discretisation=discretisation,
        plant_units=plant_units,
        plant_axes=plant_axes,
        plant_matrix_deg=matrix,
        pairing=pairing,
        reference=traj,
        amplitude_deg=amplitude,
        period_s=period,
        step_on_s=step_on,
        step_off_s=step_off,
        step_window_start_s=step_window,
        duration_s=duration,
        rate_hz=rate,
        driver=driver,
        driver_options={
            "plant": str(plant) if plant else None,
            "plant_sample": plant_sample,
            "faults": list(fault) if fault else None,
            "port": port,
            "baudrate": baud,
            "address": address,
            "name": device_name,
            "recording": str(replay_from) if replay_from else None,
        },
        seed=seed,
        realtime=realtime,
        safety=SafetyLimits(
            input_limit=max_duty,
            angle_limit_deg=angle_limit,
            thermal_window_s=thermal_window,
            thermal_max_mean_duty=thermal_max_duty,
        ),
        label=label,
    )
    if driver == "replay":
        spec = _replay_of(spec, replay_from, ctx)
    execute(spec, out=out, overwrite=overwrite, as_json=as_json, quiet=quiet, dry_run=dry_run)


def _plant_matrix(
    units: str, text: str | None, driver: str, plant: Path | None
) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The identified gain matrix: given as text, or identified from the simulated limb."""
    if units != "identified":
        if text is not None:
            raise ConfigError("--plant-matrix goes with --plant-units identified")
        return None
    if text is not None:
        rows = [row.split(",") for row in text.split(";")]
        try:
            values = [[float(cell) for cell in row] for row in rows]
        except ValueError:
            raise ConfigError(
                f"--plant-matrix {text!r} must be four numbers: 'a,b;c,d' (rows yaw, pitch)"
            ) from None
        if [len(row) for row in values] != [2, 2]:
            raise ConfigError(
                f"--plant-matrix {text!r} must be four numbers: 'a,b;c,d' (rows yaw, pitch)"
            )
        return ((values[0][0], values[0][1]), (values[1][0], values[1][1]))
    if driver != "sim":
        raise ConfigError(
            "--plant-units identified on a real limb needs --plant-matrix "
            "(e.g. from daq model show on a plant fitted to its logs)"
        )
    from daq.sim.model import identified_gain_matrix
    from daq.sim.params import LimbParams

    g = identified_gain_matrix(LimbParams.load(plant) if plant else LimbParams())
    return ((round(g[0][0], 3), round(g[0][1], 3)), (round(g[1][0], 3), round(g[1][1], 3)))


def _replay_of(spec: TrialSpec, recording: Path | None, ctx: typer.Context) -> TrialSpec:
    """The recording's own spec, with only the options given on the command line changed."""
    from dataclasses import replace

    from daq.replay import replay_spec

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
    base = replay_spec(recording, {})
    return base.with_changes(**changes, safety=replace(base.safety, **safety))


def execute(
    spec: TrialSpec,
    *,
    out: Path | None,
    overwrite: bool = False,
    as_json: bool = False,
    quiet: bool = False,
    dry_run: bool = False,
) -> dict[str, Any]:
    """Run a :class:`~daq.trial.TrialSpec` as the CLI does and print its summary."""
    from daq.console import ProgressDisplay, stdout, summary_lines
    from daq.loop import TimingLoop
    from daq.metrics import summary
    from daq.recording.reader import load
    from daq.report import jsonable
    from daq.trial import default_recording_name, resolve_output, run_trial

    spec.check()  # a bad reference, plant file or driver option fails here, before any file
    path = resolve_output(out, default_recording_name(spec), overwrite=overwrite)
    if dry_run:
        stdout.print_json(json.dumps(spec.to_dict()))
        return {}
    loops: list[TimingLoop] = []
    subscribers = [] if quiet or as_json else [ProgressDisplay()]
    try:
        result = run_trial(
            spec, path, subscribers=subscribers, on_built=loops.append, overwrite=overwrite
        )
        outcome = result.outcome
    except KeyboardInterrupt as exc:
        by = "SIGTERM" if exc.args == ("SIGTERM",) else "Ctrl-C"
        if loops and loops[0].outcome is not None:
            raise TrialInterruptedError(
                by, f"{loops[0].outcome.reason}; recording kept: {path}"
            ) from None
        raise TrialInterruptedError(by, f"interrupted by {by}") from None
    row = summary(load(path))
    if spec.driver == "replay":
        from daq.replay import compare_commands

        diff = compare_commands(load(spec.driver_options["recording"]), load(path))
        row["replay"] = diff.to_dict()
    if as_json:
        print(json.dumps(jsonable(row)))
    else:
        print("\n".join(summary_lines(row)))
        if "replay" in row:
            print(f"{'replay':<15} {row['replay']['summary']}")
    if not outcome.ok:
        raise TrialEndedError(
            f"trial ended early ({outcome.exit_status}): {outcome.reason}; recording kept: {path}"
        )
    return row


class TrialEndedError(DaqError):
    """The trial ran but did not complete."""


class TrialInterruptedError(DaqError):
    """Ctrl-C or SIGTERM stopped the trial; exits 130 or 143 as shells expect."""

    def __init__(self, by: str, message: str) -> None:
        super().__init__(message)
        self.exit_code = 143 if by == "SIGTERM" else 130
