"""``daq model``: calibrate the simulated limb on open-loop logs, check it, show it."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.core.errors import ConfigError

if TYPE_CHECKING:
    from collections.abc import Sequence

    from daq.model.calibration import FullCalibration, LogScore, Validation
    from daq.model.scoring import Score, Scored
    from daq.sim.params import LimbParams

app = typer.Typer(
    help="The simulated limb's model: fit it to open-loop logs, check it, show it.",
    no_args_is_help=True,
)

FORMATS = ("table", "json")


WeightingOption = Annotated[
    str,
    typer.Option(
        "--closed-loop-weighting",
        help="How the joint fit weighs the closed-loop logs: sample (each sample the "
        "same; the shipped fit's) or log (each log the same, whatever its length).",
    ),
]
"""``fit`` and ``validate`` alike (checked by ``daq.model.joint.closed_loop_divisors``)."""
FormatOption = Annotated[str, typer.Option("--format", "-f", help="table or json.")]
"""Every ``daq model`` command's output: a table to read or JSON (checked by ``_format``)."""
PlantOption = Annotated[
    Path | None, typer.Option(help="A plant parameter file.", show_default="the shipped fit")
]
"""The plant ``check`` and ``show`` take (``_params`` loads it)."""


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
            help="Open-loop input/output CSV pairs (paired by the number ending their names; "
            "the output log has 'output' in its name), folders of them, .mcap recordings "
            "(open-loop runs, and closed-loop trials: the imported paper logs or ours), or the "
            "paper's data folder (babble/, trajectories/, steps/)."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The parameter file to write.")] = Path(
        "plant.json"
    ),
    leave_one_out: Annotated[
        bool,
        typer.Option(
            help="Also refit the open-loop stage without each run in turn and score it on "
            "that run (daq model validate does this for the whole fit)."
        ),
    ] = False,
    include_misaligned: Annotated[
        bool, typer.Option(help="Fit on runs whose time axis looks stretched, too.")
    ] = False,
    max_evaluations: Annotated[
        int,
        typer.Option(help="Joint fit: at most this many least-squares iterations per start."),
    ] = 30,
    weighting: WeightingOption = "sample",
    fmt: FormatOption = "table",
) -> None:
    """Fit the simulated limb's parameters to logs and write them to a file.

    Open-loop runs fit the limb; closed-loop logs are re-run in simulation (the recorded
    controller, gains and reference, through the same controller code as daq run) and fit
    the limb jointly with them, together with how the lab's loop ran (the controller
    model's scale). Scores printed here are on the training data; daq model validate gives
    the held-out ones.

    Example: daq model fit ../shared/paper-data --out plant.json
    """
    import sys
    import tempfile

    from daq.core.files import check_folders_above
    from daq.model.calibration import calibrate_all, load_data
    from daq.model.joint import closed_loop_divisors

    fmt = _format(fmt)
    if max_evaluations < 1:
        raise ConfigError(f"--max-evaluations must be at least 1, got {max_evaluations}")
    if out.suffix.lower() != ".json":
        raise ConfigError(f"--out {out} must name a .json file")
    closed_loop_divisors([], weighting)  # refuses an unknown weighting before any work
    check_folders_above(out)
    try:  # the folder before the fit, not after it: a fit takes minutes
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot make its folder ({exc.strerror or exc})") from None
    with tempfile.TemporaryDirectory(prefix="daq-fit-") as work:
        runs, logs = load_data(paths, Path(work))
        calibration = calibrate_all(
            runs,
            logs,
            include_misaligned=include_misaligned,
            leave_one_out=leave_one_out,
            max_nfev=max_evaluations,
            weighting=weighting,
            progress=(lambda line: print(line, file=sys.stderr)) if fmt == "table" else None,
        )
    try:
        calibration.params.save(out)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot write it ({exc.strerror or exc})") from None
    rescored = _rescored(calibration)
    if fmt == "json":
        print(json.dumps(_fit_json(calibration, rescored, out)))
    else:
        print("\n".join(_fit_table(calibration, rescored)))
        print(f"wrote {out}")


def _rescored(calibration: FullCalibration) -> list[tuple[Any, Score]]:
    """Each open-loop run's report and the final plant's strict score on it."""
    return (
        [(r, r.model) for r in calibration.open_loop.runs]
        if calibration.joint is None
        else [(r, _strict(calibration, r.name)) for r in calibration.open_loop.runs]
    )


def _strict(calibration: FullCalibration, name: str) -> Score:
    return calibration.final_scores[name]


def _fit_json(
    calibration: FullCalibration, rescored: list[tuple[Any, Score]], out: Path
) -> dict[str, Any]:
    from daq.model.scoring import offset_rule, pooled

    stage = calibration.open_loop
    used = [(r, s) for r, s in rescored if r.used]
    result: dict[str, Any] = {
        "plant": str(out),
        "scores_on": "training data (daq model validate gives held-out scores)",
        "offset_rule": offset_rule("rest", calibration.params.bend.offset_relax_per_s),
        "runs": [r.to_dict() | {"model": s.to_dict()} for r, s in rescored],
        "pooled": {
            "model": pooled([s for _, s in used]).to_dict(),
            "baseline": pooled([r.baseline for r, _ in used]).to_dict(),
        },
        "closed_loop": [score.to_dict() for score in calibration.logs],
        "lab_loop": calibration.params.to_dict()["lab_loop"],
        "evaluations": stage.evaluations
        + (calibration.joint.evaluations if calibration.joint else 0),
    }
    if used and all(r.loo_model is not None for r, _ in used):
        result["pooled"]["leave_one_out_open_loop_stage"] = pooled(
            [r.loo_model for r, _ in used]
        ).to_dict()
        result["pooled"]["leave_one_out_baseline"] = pooled(
            [r.loo_baseline for r, _ in used]
        ).to_dict()
    return result


def _pair(score: Score | None) -> str:
    return (
        "     -/-     "
        if score is None
        else f"{score.rms_yaw_deg:5.2f}/{score.rms_pitch_deg:<5.2f}"
    )


def _fit_table(calibration: FullCalibration, rescored: list[tuple[Any, Score]]) -> list[str]:
    from daq.model.scoring import pooled

    loo = any(r.loo_model is not None for r, _ in rescored)
    head = f"{'run':<22} {'samples':>7} {'scale':>5} {'fit':>3}  {'model':^11}  {'1st-order':^11}"
    if loo:
        head += f"  {'LOO stage':^11}  {'LOO 1st-ord':^11}"
    lines = [
        "Open loop, training runs: RMS error, yaw/pitch deg (strict: rest offset from the "
        "samples before the first command, not scored, relaxing at "
        f"{calibration.params.bend.offset_relax_per_s:.4g}/s)",
        head,
    ]
    for r, s in rescored:
        line = (
            f"{r.name:<22} {r.samples:>7} {r.time_scale:>5.2f} {'yes' if r.used else 'no':>3}  "
            f"{_pair(s)}  {_pair(r.baseline)}"
        )
        if loo:
            line += f"  {_pair(r.loo_model)}  {_pair(r.loo_baseline)}"
        lines.append(line)
    used = [(r, s) for r, s in rescored if r.used]
    line = (
        f"{'pooled (fitted runs)':<22} {sum(s.samples for _, s in used):>7} {'':>5} {'':>3}  "
        f"{_pair(pooled([s for _, s in used]))}  {_pair(pooled([r.baseline for r, _ in used]))}"
    )
    lines.append(line)
    skipped = [r.name for r, _ in rescored if not r.used]
    if skipped:
        lines.append(f"left out of the fit as misaligned (time scale != 1): {', '.join(skipped)}")
    if calibration.logs:
        lines += ["", *_log_table(calibration.logs, "Closed loop, training logs")]
        lab = calibration.params.lab_loop
        lines.append(
            f"lab loop (fitted): controller model = {lab.model_scale:.4g} x the limb's "
            f"identified gain; {lab.pi_form} PI; {lab.rate_hz:g} Hz"
        )
    return lines


def _log_table(scores: Sequence[LogScore], title: str) -> list[str]:
    lines = [
        f"{title}: mean absolute tracking error, yaw/pitch deg (the paper's rule)",
        f"{'log':<40} {'K_P':>4}  {'log':^11}  {'simulated':^11}  {'ratio':^11}",
    ]
    for score in scores:
        lines.append(
            f"{score.name[:40]:<40} {score.kp:>4g}"
            f"  {score.log_mae[0]:5.2f}/{score.log_mae[1]:<5.2f}"
            f"  {score.sim_mae[0]:5.2f}/{score.sim_mae[1]:<5.2f}"
            f"  {score.ratio[0]:5.2f}/{score.ratio[1]:<5.2f}"
        )
    return lines


@app.command("check")
def check(
    inputs: Annotated[Path, typer.Option("--inputs", help="Commands: time_s,u1,u2.")],
    outputs: Annotated[Path, typer.Option("--outputs", help="Logged bend: time_s,yaw,pitch.")],
    plant: PlantOption = None,
    fmt: FormatOption = "table",
    offset: Annotated[
        str,
        typer.Option(
            help="The run's rest offset: rest (samples before the first non-zero command, "
            "else the first sample) or first (the first sample). Either is left unscored; "
            "the offset relaxes as the plant's bend.offset_relax_per_s says (0 holds it)."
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
    from daq.core.files import check_output_file
    from daq.model.runs import load_csv_pair
    from daq.model.scoring import OFFSET_RULES, offset_rule, place, score, simulate_run

    fmt = _format(fmt)
    if offset not in OFFSET_RULES:
        raise ConfigError(f"unknown offset {offset!r}; choose one of: {', '.join(OFFSET_RULES)}")
    if not (math.isfinite(time_scale) and time_scale > 0):
        raise ConfigError(f"--time-scale must be positive, got {time_scale:g}")
    if out is not None:
        if out.suffix.lower() != ".csv":
            raise ConfigError(f"--out {out} must name a .csv file")
        check_output_file(out)
    params = _params(plant)
    run = load_csv_pair(inputs, outputs).scaled(time_scale)
    relax = params.bend.offset_relax_per_s
    placed = place(simulate_run(params, run), run, offset, relax)
    result = score(placed.residual(run), len(run.output_times), placed.dropped)
    if out is not None:
        from daq.model.scoring import write_angles

        try:
            write_angles(out, run.output_times, placed.predicted)
        except OSError as exc:
            raise ConfigError(f"--out {out}: cannot write it ({exc.strerror or exc})") from None
    if fmt == "json":
        print(json.dumps(_check_json(run.name, result, placed, offset, relax, time_scale, out)))
        return
    dropped = ", ".join(f"{n} {why}" for why, n in result.dropped.items() if n) or "none"
    print(
        f"{outputs.name}: RMS yaw {result.rms_yaw_deg:.2f} deg, pitch "
        f"{result.rms_pitch_deg:.2f} deg over {result.samples} of {result.rows} samples "
        f"(left out: {dropped}; open loop)"
    )
    print(f"offset: {offset_rule(offset, relax)}")
    print(f"limb: {BABBLE_SPEED}")
    if out is not None:
        print(f"wrote {out}")


BABBLE_SPEED = (
    "the babble runs' thermal speed (a lab CSV log is a babble run: "
    "actuators.thermal_time_scale is not applied)"
)


def _check_json(
    name: str,
    result: Score,
    placed: Scored,
    offset: str,
    relax: float,
    time_scale: float,
    out: Path | None,
) -> dict[str, Any]:
    from daq.model.scoring import offset_rule

    return {
        "run": name,
        **result.to_dict(),
        "offset": {
            "rule": offset_rule(offset, relax),
            "yaw_deg": round(float(placed.offset[0]), 4),
            "pitch_deg": round(float(placed.offset[1]), 4),
            "relax_per_s": relax,
        },
        "time_scale": time_scale,
        "thermal_speed": BABBLE_SPEED,
        "open_loop": True,
        **({"out": str(out)} if out is not None else {}),
    }


@app.command("validate")
def validate(
    paths: Annotated[
        list[Path],
        typer.Argument(
            help="The data, as for daq model fit: the paper's data folder, open-loop CSV pairs "
            "or folders, and .mcap recordings (open- and closed-loop)."
        ),
    ],
    max_evaluations: Annotated[
        int,
        typer.Option(
            help="Joint fit per fold: at most this many least-squares iterations per start."
        ),
    ] = 30,
    weighting: WeightingOption = "sample",
    part: Annotated[
        str | None,
        typer.Option(help="Only one part: open-loop or closed-loop (default: both)."),
    ] = None,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs",
            "-j",
            help="Worker processes the folds run in (1: one after another in this one); "
            "the figures are the same.",
            show_default="one per CPU",
            envvar="DAQ_JOBS",
        ),
    ] = None,
    fmt: FormatOption = "table",
) -> None:
    """Held-out validation: leave-one-run-out over the open-loop runs, leave-one-trial-out
    over the closed-loop logs. Every fold is fitted without the data it is scored on.

    Example: daq model validate ../shared/paper-data
    """
    import os
    import sys
    import tempfile
    import time

    from daq.model.calibration import load_data, validate_all
    from daq.model.joint import closed_loop_divisors

    fmt = _format(fmt)
    if max_evaluations < 1:
        raise ConfigError(f"--max-evaluations must be at least 1, got {max_evaluations}")
    if part not in (None, "open-loop", "closed-loop"):
        raise ConfigError(f"unknown part {part!r}; choose open-loop or closed-loop")
    parts = ("open-loop", "closed-loop") if part is None else (part,)
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    closed_loop_divisors([], weighting)  # refuses an unknown weighting before any work
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="daq-validate-") as work:
        runs, logs = load_data(paths, Path(work))
        if len(runs) < 2 and not logs:
            raise ConfigError("nothing to validate: give at least two open-loop runs")
        result = validate_all(
            runs,
            logs,
            max_nfev=max_evaluations,
            parts=parts,
            weighting=weighting,
            jobs=jobs or os.cpu_count() or 1,
            progress=lambda line: print(line, file=sys.stderr, flush=True),
        )
    elapsed = time.monotonic() - started
    if fmt == "json":
        print(json.dumps(_validate_json(result, elapsed)))
        return
    print("\n".join(_validate_table(result, elapsed)))


def _validate_json(result: Validation, elapsed: float) -> dict[str, Any]:
    from daq.model.validate import OFFSET_RULE, pooled_folds

    pooled = pooled_folds(result.open_loop) if result.open_loop else {}
    return {
        "offset_rule": OFFSET_RULE,
        "open_loop": [f.to_dict() for f in result.open_loop],
        "open_loop_pooled": {k: v.to_dict() for k, v in pooled.items()},
        "left_out_as_misaligned": result.skipped,
        "closed_loop": [
            score.to_dict()
            | {
                "lab_loop_fitted": unknowns.to_dict(),
                "thermal_time_scale_fitted": thermal,
            }
            for (score, unknowns), thermal in zip(
                result.closed_loop, result.closed_loop_thermal, strict=True
            )
        ],
        "targets": [
            {"target": name, "met": met, "figures": figures}
            for name, met, figures in result.targets()
        ],
        "elapsed_s": round(elapsed, 1),
    }


def _validate_table(result: Validation, elapsed: float) -> list[str]:
    from daq.model.validate import OFFSET_RULE, pooled_folds

    lines: list[str] = []
    if result.open_loop:
        lines += [
            "Open loop, each run held out: strict RMS error, yaw/pitch deg",
            f"  ({OFFSET_RULE})",
            f"{'held-out run':<22} {'samples':>7}  {'model':^11}  {'hold first':^11}  "
            f"{'1st-order':^11}",
        ]
        for fold in result.open_loop:
            lines.append(
                f"{fold.run:<22} {fold.model.samples:>7}  {_pair(fold.model)}  "
                f"{_pair(fold.hold)}  {_pair(fold.first_order)}"
            )
        pooled = pooled_folds(result.open_loop)
        lines.append(
            f"{'pooled':<22} {pooled['model'].samples:>7}  {_pair(pooled['model'])}  "
            f"{_pair(pooled['hold_first_sample'])}  {_pair(pooled['first_order_lag'])}"
        )
        if result.skipped:
            lines.append(f"left out as misaligned: {', '.join(result.skipped)}")
    if result.closed_loop:
        lines += [
            "",
            *_log_table([s for s, _ in result.closed_loop], "Closed loop, each log held out"),
        ]
    lines += ["", "Targets:"]
    for name, met, figures in result.targets():
        lines.append(f"  {'met    ' if met else 'NOT met'}  {name}: {figures}")
    lines.append(f"validated in {elapsed:.0f} s")
    return lines


@app.command("show")
def show(
    plant: PlantOption = None,
    fmt: FormatOption = "table",
) -> None:
    """Every parameter with its unit and reason, the limb's identified gain matrix, and the
    loop gain each controller model gives on it."""
    from daq.model.closedloop import loop_gains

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


@app.command("gravity")
def gravity(
    recording: Annotated[
        Path, typer.Argument(help="An imported lab log with setpoints (daq import --setpoints).")
    ],
    check_on: Annotated[
        list[Path] | None,
        typer.Option("--check", help="Imported logs to score the fitted load on, repeatable."),
    ] = None,
    mount: Annotated[
        str, typer.Option(help="vertical (hanging down, the lab's rig) or horizontal.")
    ] = "vertical",
    as_json: Annotated[bool, typer.Option("--json", help="Print the fit as JSON.")] = False,
) -> None:
    """Fit the gravity load's sag to a log's holds (the lab's mean of y - setpoint); score
    it on other logs, which the fit never saw (docs/disturbance.md)."""
    import json

    from daq.core.errors import ConfigError
    from daq.model import gravity as calibration
    from daq.sim.disturbance import MOUNTS

    if mount not in MOUNTS:
        raise ConfigError(f"--mount must be one of {', '.join(MOUNTS)}, got {mount!r}")
    fitted = calibration.fit(recording, mount)
    checks = [(path, calibration.score(path, mount, fitted.sag_deg)) for path in check_on or []]
    if as_json:
        document = {
            "fit": {"recording": recording.name} | fitted.describe(),
            "checks": [{"recording": p.name} | c.describe() for p, c in checks],
        }
        print(json.dumps(document, indent=2))
        return
    print(f"{mount} mounting: sag {fitted.sag_deg:.1f} deg (fitted on {recording.name})")
    for title, result in [(f"fit, {recording.name}", fitted)] + [
        (f"check, {path.name} (not fitted)", check) for path, check in checks
    ]:
        print(f"{title}: rms {result.rms_deg:.2f} deg of the lab mean")
        for hold, sim in zip(result.holds, result.simulated, strict=True):
            print(
                f"  hold ({hold.target[0]:g}, {hold.target[1]:g}): lab mean yaw "
                f"{hold.lab_mean[0]:+.2f}, pitch {hold.lab_mean[1]:+.2f}; simulated yaw "
                f"{sim[0]:+.2f}, pitch {sim[1]:+.2f}"
            )
