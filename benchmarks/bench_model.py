"""The simulated limb's fidelity targets and the speed of the path that fits it.

python -m benchmarks model          # batch path vs timing loop only
DAQ_BENCH_PAPER=1 python -m benchmarks model   # also the fit and the validation (~15 min)

With the paper's logs ($DAQ_PAPER_DATA, else ../shared/paper-data beside the checkout) and
DAQ_BENCH_PAPER=1 it times ``daq model fit`` and ``daq model validate`` on all of them and
prints every figure the fidelity targets are judged by (docs/decisions/).
"""

from __future__ import annotations

import asyncio
import os
import tempfile
import time
from pathlib import Path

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


def run() -> list[Result]:
    results = speed()
    if os.environ.get("DAQ_BENCH_PAPER") and (paper_data() / "babble").is_dir():
        results += fidelity()
    return results
