"""``daq model``: calibrate the simulated limb on open-loop logs, check it, show it."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.errors import ConfigError

if TYPE_CHECKING:
    from daq.sim.fit import Calibration, Score
    from daq.sim.params import LimbParams

app = typer.Typer(
    help="The simulated limb's model: fit it to open-loop logs, check it, show it.",
    no_args_is_help=True,
)

FORMATS = ("table", "json")


def _format(fmt: str) -> str:
    if fmt not in FORMATS:
        raise ConfigError(f"unknown format {fmt!r}; choose one of: {', '.join(FORMATS)}")
    return fmt


def _params(plant: Path | None) -> LimbParams:
    from daq.sim.params import LimbParams

    return LimbParams.load(plant) if plant else LimbParams()


@app.command("fit")
def fit(
    paths: Annotated[
        list[Path],
        typer.Argument(
            help="Input/output CSV pairs (paired by the number ending their names; the output "
            "log has 'output' in its name), folders of them, or open-loop .mcap recordings."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The parameter file to write.")] = Path(
        "plant.json"
    ),
    leave_one_out: Annotated[
        bool,
        typer.Option(help="Also refit without each run in turn and score it on that run."),
    ] = False,
    include_misaligned: Annotated[
        bool, typer.Option(help="Fit on runs whose time axis looks stretched, too.")
    ] = False,
    fmt: Annotated[str, typer.Option("--format", "-f", help="table or json.")] = "table",
) -> None:
    """Fit the simulated limb's parameters to open-loop logs and write them to a file.

    Example: daq model fit ../shared/paper-data/babble/ --out plant.json --leave-one-out
    """
    import sys

    from daq.sim.fit import calibrate, pair_files

    fmt = _format(fmt)
    runs = pair_files(paths)
    calibration = calibrate(
        runs,
        include_misaligned=include_misaligned,
        leave_one_out=leave_one_out,
        progress=(lambda line: print(line, file=sys.stderr)) if fmt == "table" else None,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    calibration.params.save(out)
    if fmt == "json":
        print(json.dumps(_fit_json(calibration, out)))
    else:
        print("\n".join(_fit_table(calibration)))
        print(f"wrote {out}")


def _fit_json(calibration: Calibration, out: Path) -> dict[str, Any]:
    from daq.sim.fit import pooled

    used = [r for r in calibration.runs if r.used]
    result: dict[str, Any] = {
        "plant": str(out),
        "runs": [r.to_dict() for r in calibration.runs],
        "pooled": {
            "model": pooled([r.model for r in used]).to_dict(),
            "baseline": pooled([r.baseline for r in used]).to_dict(),
        },
        "evaluations": calibration.evaluations,
    }
    if used and all(r.loo_model is not None for r in used):
        result["pooled"]["leave_one_out_model"] = pooled([r.loo_model for r in used]).to_dict()  # type: ignore[misc]
        result["pooled"]["leave_one_out_baseline"] = pooled(
            [r.loo_baseline for r in used]  # type: ignore[misc]
        ).to_dict()
    return result


def _pair(score: Score | None) -> str:
    return (
        "     -/-     "
        if score is None
        else f"{score.rms_yaw_deg:5.2f}/{score.rms_pitch_deg:<5.2f}"
    )


def _fit_table(calibration: Calibration) -> list[str]:
    from daq.sim.fit import pooled

    loo = any(r.loo_model is not None for r in calibration.runs)
    head = f"{'run':<22} {'samples':>7} {'scale':>5} {'fit':>3}  {'model':^11}  {'1st-order':^11}"
    if loo:
        head += f"  {'LOO model':^11}  {'LOO 1st-ord':^11}"
    lines = [
        "RMS error, yaw/pitch deg (open loop, strict: rest offset from samples before the "
        "first command, not scored)",
        head,
    ]
    for r in calibration.runs:
        line = (
            f"{r.name:<22} {r.samples:>7} {r.time_scale:>5.2f} {'yes' if r.used else 'no':>3}  "
            f"{_pair(r.model)}  {_pair(r.baseline)}"
        )
        if loo:
            line += f"  {_pair(r.loo_model)}  {_pair(r.loo_baseline)}"
        lines.append(line)
    used = [r for r in calibration.runs if r.used]
    line = (
        f"{'pooled (fitted runs)':<22} {sum(r.samples for r in used):>7} {'':>5} {'':>3}  "
        f"{_pair(pooled([r.model for r in used]))}  {_pair(pooled([r.baseline for r in used]))}"
    )
    if loo and all(r.loo_model is not None and r.loo_baseline is not None for r in used):
        line += (
            f"  {_pair(pooled([r.loo_model for r in used]))}"  # type: ignore[misc]
            f"  {_pair(pooled([r.loo_baseline for r in used]))}"  # type: ignore[misc]
        )
    lines.append(line)
    skipped = [r.name for r in calibration.runs if not r.used]
    if skipped:
        lines.append(f"left out of the fit as misaligned (time scale != 1): {', '.join(skipped)}")
    return lines


@app.command("check")
def check(
    inputs: Annotated[Path, typer.Option("--inputs", help="Commands: time_s,u1,u2.")],
    outputs: Annotated[Path, typer.Option("--outputs", help="Logged bend: time_s,yaw,pitch.")],
    plant: Annotated[
        Path | None, typer.Option(help="A plant parameter file.", show_default="the shipped fit")
    ] = None,
    fmt: Annotated[str, typer.Option("--format", "-f", help="table or json.")] = "table",
    offset: Annotated[
        str,
        typer.Option(
            help="The run's rest offset: rest (samples before the first non-zero command, "
            "else the first sample) or first (the first sample). Either is left unscored."
        ),
    ] = "rest",
    time_scale: Annotated[
        float, typer.Option(help="Stretch the command times by this (1 = as logged).")
    ] = 1.0,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Write the simulated angles at every log time (time_s,yaw_deg,pitch_deg, "
            "offset included, scored or not) to this CSV file.",
        ),
    ] = None,
) -> None:
    """Simulate the model open loop on logged commands; print its strict RMS error per axis.

    Nothing is estimated from the outputs scored: the rest offset comes from samples that
    are left out of the score.

    Example: daq model check --inputs pwm_babble1.csv --outputs pwm-babble-output-1.csv
    """
    from daq.sim.fit import OFFSET_RULES, load_csv_pair, place, score, simulate_run

    fmt = _format(fmt)
    if offset not in OFFSET_RULES:
        raise ConfigError(f"unknown offset {offset!r}; choose one of: {', '.join(OFFSET_RULES)}")
    if not (math.isfinite(time_scale) and time_scale > 0):
        raise ConfigError(f"--time-scale must be positive, got {time_scale:g}")
    if out is not None and out.suffix.lower() != ".csv":
        raise ConfigError(f"--out {out} must name a .csv file")
    params = _params(plant)
    run = load_csv_pair(inputs, outputs).scaled(time_scale)
    placed = place(simulate_run(params, run), run, offset)
    result = score(placed.residual(run), len(run.output_times), placed.dropped)
    if out is not None:
        from daq.sim.fit import write_angles

        write_angles(out, run.output_times, placed.predicted)
    if fmt == "json":
        print(
            json.dumps(
                {
                    "run": run.name,
                    **result.to_dict(),
                    "offset": {
                        "rule": OFFSET_RULES[offset],
                        "yaw_deg": round(float(placed.offset[0]), 4),
                        "pitch_deg": round(float(placed.offset[1]), 4),
                    },
                    "time_scale": time_scale,
                    "open_loop": True,
                    **({"out": str(out)} if out is not None else {}),
                }
            )
        )
        return
    dropped = ", ".join(f"{n} {why}" for why, n in result.dropped.items() if n) or "none"
    print(
        f"{outputs.name}: RMS yaw {result.rms_yaw_deg:.2f} deg, pitch "
        f"{result.rms_pitch_deg:.2f} deg over {result.samples} of {result.rows} samples "
        f"(left out: {dropped}; open loop)"
    )
    print(f"offset: {OFFSET_RULES[offset]}")
    if out is not None:
        print(f"wrote {out}")


@app.command("show")
def show(
    plant: Annotated[
        Path | None, typer.Option(help="A plant parameter file.", show_default="the shipped fit")
    ] = None,
    fmt: Annotated[str, typer.Option("--format", "-f", help="table or json.")] = "table",
) -> None:
    """Every parameter with its unit and reason, the limb's identified gain matrix, and the
    loop gain each controller model gives on it."""
    from daq.closedloop import loop_gains

    fmt = _format(fmt)
    params = _params(plant)
    gains = loop_gains(params)
    if fmt == "json":
        print(json.dumps({"source": params.source, "parameters": params.to_dict(), **gains}))
        return
    print(f"source: {params.source}")
    rows = params.describe()
    width = max(len(name) for name, *_ in rows)
    for name, value, unit, why in rows:
        print(f"{name:<{width}}  {value:>24}  {unit:<16} {why}")
    g = gains["identified_matrix_deg"]
    print(
        f"\nidentified gain matrix (deg per unit duty, rows yaw/pitch, columns u1/u2; "
        f"{gains['identified_note']}):\n  [[{g[0][0]:.2f}, {g[0][1]:.2f}], "
        f"[{g[1][0]:.2f}, {g[1][1]:.2f}]]"
    )
    print("loop gain G_sim * G_model^-1 per controller model (singular values; 1 = as designed):")
    for units, info in gains["loop_gain"].items():
        low, high = info["singular_values"]
        print(f"  {units:<10} {low:10.4g} .. {high:<10.4g}")
