"""The simulated limb's fidelity targets and the speed of the path that fits it.

python -m benchmarks model          # batch path vs timing loop only
DAQ_BENCH_PAPER=1 python -m benchmarks model   # also the fit and the validation (~15 min)
DAQ_BENCH_VALIDATE=1 python -m benchmarks model   # daq model validate's CLI, timed
DAQ_BENCH_VALIDATE=1 DAQ_BENCH_BEFORE=../old python -m benchmarks model   # and beside it,
                                    # the same command in another checkout (the code before)
DAQ_BENCH_VALIDATE=closed-loop ...  # only its closed-loop part (--part closed-loop)

With the paper's logs ($DAQ_PAPER_DATA, else ../shared/paper-data beside the checkout) and
DAQ_BENCH_PAPER=1 it times ``daq model fit`` and ``daq model validate`` on all of them and
prints every figure the fidelity targets are judged by (docs/decisions/). With
DAQ_BENCH_VALIDATE=1 it runs ``daq model validate`` as a user does (a fresh process, JSON out)
on the paper's data, whole and its closed-loop part alone; with DAQ_BENCH_BEFORE naming
another checkout it runs the same commands there in the same run, one after the other, and
compares every figure of the JSON (each fold's) between the two.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks import Result
from daq.core.clock import VirtualClock
from daq.core.loop import TimingLoop
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.drivers.sim import SimDriver
from daq.model.closedloop import law_of, noiseless, tick_reference
from daq.sim.batch import run_closed_loop
from daq.sim.params import LimbParams
from daq.trial.spec import TrialSpec

REPO = Path(__file__).resolve().parents[1]


def paper_data() -> Path:
    return Path(os.environ.get("DAQ_PAPER_DATA", REPO.parent / "shared" / "paper-data"))


def speed() -> list[Result]:
    params = noiseless(LimbParams())
    spec = TrialSpec(
        reference="paper",
        period_s=60.0,
        duration_s=60.0,
        safety=SafetyLimits(thermal_max_mean_duty=1.0, stall_s=1e6),
    )
    settings = spec.loop_settings()
    clock = VirtualClock()
    loop = TimingLoop(
        SimDriver(clock, params),
        spec.make_controller(),
        spec.make_reference(),
        clock,
        settings,
        SafetyMonitor(spec.safety, settings.period_s),
    )
    start = time.perf_counter()
    asyncio.run(loop.run({}))
    timing = time.perf_counter() - start
    reference = tick_reference(spec.make_reference(), spec.rate_hz, settings.ticks)
    law = law_of(spec.make_controller())
    run_closed_loop(params, law, reference, rate_hz=spec.rate_hz, ticks=settings.ticks)  # compile
    start = time.perf_counter()
    for _ in range(20):
        run_closed_loop(params, law, reference, rate_hz=spec.rate_hz, ticks=settings.ticks)
    batch = (time.perf_counter() - start) / 20
    return [
        Result("60 s paper trajectory, timing loop", timing, "s", "virtual clock, noiseless limb"),
        Result("60 s paper trajectory, batch path", batch * 1e3, "ms", "the same samples"),
        Result("batch speed-up", timing / batch, "x"),
    ]


def fidelity() -> list[Result]:
    from daq.model.closedloop import calibrate_all, load_data, validate_all
    from daq.model.validate import pooled_folds

    data = paper_data()
    results: list[Result] = []
    with tempfile.TemporaryDirectory() as work:
        runs, logs = load_data([data], Path(work))
        start = time.perf_counter()
        calibrate_all(runs, logs)
        results.append(
            Result(
                "daq model fit, all the paper's data",
                time.perf_counter() - start,
                "s",
                "target <= 300 s",
            )
        )
        start = time.perf_counter()
        validation = validate_all(runs, logs)
        elapsed = time.perf_counter() - start
    results.append(Result("daq model validate, all folds", elapsed, "s", "target <= 900 s"))
    pooled = pooled_folds(validation.open_loop)
    for key, label in (
        ("model", "model"),
        ("hold_first_sample", "hold"),
        ("first_order_lag", "1st-order lag"),
    ):
        score = pooled[key]
        results.append(Result(f"open loop held out, {label}, yaw", score.rms_yaw_deg, "deg RMS"))
        results.append(
            Result(f"open loop held out, {label}, pitch", score.rms_pitch_deg, "deg RMS")
        )
    for score, _ in validation.closed_loop:
        for axis, name in ((0, "yaw"), (1, "pitch")):
            results.append(
                Result(
                    f"{score.name[:30]} {name}",
                    score.ratio[axis],
                    "x log MAE",
                    f"sim {score.sim_mae[axis]:.2f}, log {score.log_mae[axis]:.2f} deg",
                )
            )
    for name, met, figures in validation.targets():
        results.append(Result(name, float(met), "met", figures))
    return results


def validate_cli(root: Path, *args: str) -> tuple[float, dict[str, Any] | None, str]:
    """``daq model validate`` on the paper's data from the checkout ``root``: the wall time,
    its JSON (None if it failed) and its last line of stderr."""
    command = [sys.executable, "-m", "daq", "model", "validate", str(paper_data()), "-f", "json"]
    start = time.perf_counter()
    done = subprocess.run(
        [*command, *args], cwd=root, env=os.environ | {"PYTHONPATH": str(root)},
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    elapsed = time.perf_counter() - start
    last = (done.stderr.strip().splitlines() or [""])[-1]
    return elapsed, (json.loads(done.stdout) if done.returncode == 0 else None), last


def differences(a: Any, b: Any, where: str = "") -> list[str]:
    """Where two validations' JSON differ beyond 1e-9 relative (the run time aside)."""
    if isinstance(a, dict) and isinstance(b, dict):
        keys = (set(a) | set(b)) - {"elapsed_s"}
        return [d for k in sorted(keys) for d in differences(a.get(k), b.get(k), f"{where}/{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True))
                for d in differences(x, y, f"{where}[{i}]")]  # fmt: skip
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool):
        same = math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12) or (a != a and b != b)
        return [] if same else [f"{where}: {a} vs {b}"]
    return [] if a == b else [f"{where}: {a!r} vs {b!r}"]


def validation() -> list[Result]:
    from benchmarks import load_average

    before = os.environ.get("DAQ_BENCH_BEFORE")
    results: list[Result] = []
    runs: dict[tuple[str, str], tuple[float, dict[str, Any] | None, str]] = {}
    parts = (("closed-loop part", ("--part", "closed-loop")), ("whole", ()))
    if os.environ.get("DAQ_BENCH_VALIDATE") == "closed-loop":
        parts = parts[:1]  # the part the code before completes, in a third of the time
    for part, args in parts:
        checkouts = ([("before", Path(before))] if before else []) + [("now", REPO)]
        for label, root in checkouts:
            runs[(label, part)] = found = validate_cli(root, *args)
            elapsed, report, last = found
            note = f"{load_average()} after it; " + ("completed" if report else f"FAILED: {last}")
            results.append(Result(f"daq model validate, {part}, {label}", elapsed, "s", note))
        if before:
            (old, old_report, _), (new, new_report, _) = runs[("before", part)], runs[("now", part)]
            results.append(Result(f"validate {part}: speed-up", old / new, "x", "same run"))
            if old_report and new_report:
                diff = differences(old_report, new_report)
                results.append(
                    Result(f"validate {part}: figures differing (> 1e-9 rel.)", len(diff), "",
                           "; ".join(diff[:5]) or "every fold's figures equal")
                )  # fmt: skip
    return results


def run() -> list[Result]:
    results = speed()
    if os.environ.get("DAQ_BENCH_PAPER") and (paper_data() / "babble").is_dir():
        results += fidelity()
    if os.environ.get("DAQ_BENCH_VALIDATE") and (paper_data() / "babble").is_dir():
        results += validation()
    return results
