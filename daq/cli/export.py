"""``daq export controller``: the discretised controller as a C header for the firmware."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from daq.core.errors import ConfigError

app = typer.Typer(
    help="Export what the limb's firmware runs (see firmware/README.md).",
    no_args_is_help=True,
)


def _plant_matrix(
    text: str | None, units: str
) -> tuple[tuple[float, float], tuple[float, float]] | None:
    if units != "identified":
        if text is not None:
            raise ConfigError("--plant-matrix goes with --plant-units identified")
        return None
    if text is None:
        raise ConfigError(
            "--plant-units identified needs --plant-matrix 'a,b;c,d' (rows yaw, pitch): the "
            "firmware runs on a real limb, so its gain matrix must be given"
        )
    try:
        rows = [[float(cell) for cell in row.split(",")] for row in text.split(";")]
    except ValueError:
        rows = []
    if [len(row) for row in rows] != [2, 2]:
        raise ConfigError(
            f"--plant-matrix {text!r} must be four numbers: 'a,b;c,d' (rows yaw, pitch)"
        )
    return ((rows[0][0], rows[0][1]), (rows[1][0], rows[1][1]))


# ``daq export controller``'s options.
ControllerOption = Annotated[
    str, typer.Option("--controller", "-c", help="svd-hanus, svd-pi or diag-pi.")
]
KpOption = Annotated[float, typer.Option(help="Proportional gain K_P (steps of 0.001).")]
KiOption = Annotated[float, typer.Option(help="Integral gain K_I (steps of 0.001).")]
RateOption = Annotated[
    float, typer.Option(help="The firmware's control rate, Hz: its sensor rate.")
]
PiFormOption = Annotated[str, typer.Option(help="standard: K_P(1 + K_I/s); parallel: K_P + K_I/s.")]
PlantUnitsOption = Annotated[
    str, typer.Option(help="si, lab-mm or identified (with --plant-matrix).")
]
PlantMatrixOption = Annotated[
    str | None,
    typer.Option(help="identified: G in deg per unit duty, 'yaw_u1,yaw_u2;pitch_u1,pitch_u2'."),
]
PlantAxesOption = Annotated[str, typer.Option(help="lab or paper (eq. 2's rows).")]
PairingOption = Annotated[str, typer.Option(help="diag-pi: inputs driving yaw,pitch.")]
DiscretisationOption = Annotated[
    str, typer.Option(help="c2d method: tustin, zoh, euler or backward_diff.")
]
InputLimitOption = Annotated[float, typer.Option(help="Largest duty magnitude.")]
HeaderOutOption = Annotated[
    Path | None, typer.Option("--out", "-o", help="The header to write (default: stdout).")
]


@app.command("controller")
def controller(
    name: ControllerOption = "svd-hanus",
    kp: KpOption = 2.0,
    ki: KiOption = 1.5,
    rate: RateOption = 100.0,
    pi_form: PiFormOption = "standard",
    plant_units: PlantUnitsOption = "si",
    plant_matrix: PlantMatrixOption = None,
    plant_axes: PlantAxesOption = "lab",
    pairing: PairingOption = "u1,u2",
    discretisation: DiscretisationOption = "tustin",
    input_limit: InputLimitOption = 1.0,
    out: HeaderOutOption = None,
) -> None:
    """Write the discretised controller as a C header for the firmware's REFERENCE mode.

    Example: daq export controller -c svd-hanus --kp 2 --ki 1.5 --rate 100 --out controller.h,
    then build the firmware with -DFW_CONTROLLER=controller.h.
    """
    from controllers import ControllerSettings, PlantModel
    from daq.core.environment import versions
    from daq.emulator import export
    from daq.trial.spec import PAIRINGS

    if out is not None:
        _check_out(out)
    _check_numbers(kp, ki, rate, input_limit)
    if pairing not in PAIRINGS:
        raise ConfigError(f"--pairing {pairing!r}: choose one of {', '.join(PAIRINGS)}")
    matrix = _plant_matrix(plant_matrix, plant_units)
    try:
        settings = ControllerSettings(
            kp=kp,
            ki=ki,
            pi_form=pi_form,  # type: ignore[arg-type]
            rate_hz=rate,
            discretisation=discretisation,  # type: ignore[arg-type]
            plant=PlantModel(
                units=plant_units,  # type: ignore[arg-type]
                axes=plant_axes,  # type: ignore[arg-type]
                matrix_deg=matrix,
            ),
            input_limit=input_limit,
            pairing=PAIRINGS[pairing],
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    exported = export.build(name, settings)
    command = [
        "daq export controller",
        f"-c {name}",
        f"--kp {kp:g}",
        f"--ki {ki:g}",
        f"--rate {rate:g}",
        f"--pi-form {pi_form}",
        f"--plant-units {plant_units}",
        *([f"--plant-matrix '{plant_matrix}'"] if plant_matrix else []),
        f"--plant-axes {plant_axes}",
        *([f"--pairing {pairing}"] if name == "diag-pi" else []),
        f"--discretisation {discretisation}",
        f"--input-limit {input_limit:g}",
    ]
    text = export.header(exported, versions=versions(), command=command)
    if out is None:
        sys.stdout.write(text)
        return
    _write_whole(out, text)
    print(
        f"wrote {out}: {name}, K_P {kp:g}, K_I {ki:g} ({pi_form}), {rate:g} Hz, "
        f"{discretisation}, plant {plant_units}/{plant_axes}",
        file=sys.stderr,
    )


def _check_numbers(kp: float, ki: float, rate: float, input_limit: float) -> None:
    """The gains, the rate and the duty limit, each named by its option."""
    for option, value in (("--kp", kp), ("--ki", ki), ("--input-limit", input_limit)):
        if not value >= 0 or value == float("inf"):
            raise ConfigError(f"{option} must be a finite non-negative number, got {value:g}")
    if not 0 < rate < float("inf"):
        raise ConfigError(f"--rate must be a positive number of Hz, got {rate:g}")
    if not 0 < input_limit <= 1:
        raise ConfigError(f"--input-limit is a duty in (0, 1], got {input_limit:g}")


def _check_out(path: Path) -> None:
    """A header's name, in a folder that exists: checked before anything is computed."""
    from daq.core.files import check_output_file

    check_output_file(path)
    if path.suffix != ".h":
        raise ConfigError(f"--out {path}: the export is a C header; name a .h file")


def _write_whole(path: Path, text: str) -> None:
    """All or nothing: a temporary file beside ``path``, renamed over it when complete."""
    from daq.core.files import write_text_whole

    try:
        write_text_whole(path, text)
    except OSError as exc:
        raise ConfigError(f"--out {path}: cannot write it ({exc.strerror or exc})") from None
