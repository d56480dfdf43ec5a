"""The compiled kernel engine beside its references, in one run.

python -m benchmarks kernel

* the paper campaign's trials (recorded) on the kernel, on the timing loop, and
  python-control's ``input_output_response`` on the same loops (target: >= 20x);
* trial throughput on two worker processes: ten-second trials with recordings, each worker
  compiling once (numba's disk cache) before its first trial;
* a sweep of 10,000 ten-second trials (Parquet rows) on two Dask workers, beside the old
  per-point path on its first points, tables compared (target: 2,000 trials/s;
  :mod:`benchmarks.kernel_sweep`);
* start-up: ``daq --help`` and ``daq run --dry-run`` in fresh processes, with bytecode
  caches (targets 0.3 s and 0.5 s), and the whole ``daq schedule paper-campaign`` beside
  the dry run (target: at most 2x).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from benchmarks import Result
from benchmarks.bench_campaign import _python_control, _trials
from daq.campaign.schedule import load_schedule
from daq.trial.spec import TrialSpec, run_trial

SWEEP_TRIALS = 400
"""Ten-second trials per throughput run (the target names 10,000; the rate is what counts)."""


def _warm() -> None:
    from daq.sim.batch import compile_ahead

    compile_ahead()


def _batch(seeds: list[int]) -> int:
    with tempfile.TemporaryDirectory() as folder:
        for seed in seeds:
            spec = TrialSpec(reference="figure8", duration_s=10.0, seed=seed, kp=1.0 + seed % 7)
            run_trial(spec, Path(folder) / f"{seed}.mcap")
    return len(seeds)


def _throughput(trials: int, workers: int = 2) -> float:
    seeds = list(range(trials))
    chunks = [seeds[i :: workers * 8] for i in range(workers * 8)]
    with ProcessPoolExecutor(workers, initializer=_warm) as pool:
        list(pool.map(_warm_only, range(workers)))  # every worker up and compiled
        start = time.perf_counter()
        done = sum(pool.map(_batch, chunks))
        return done / (time.perf_counter() - start)


def _warm_only(_: int) -> None:
    _warm()


def _startup(*args: str) -> float:
    times = []
    for _ in range(6):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "daq", *args], check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times[1:])  # the first writes bytecode caches


def _campaign_command() -> float:
    """The whole ``daq schedule paper-campaign`` in a fresh process, into a new folder."""
    import tempfile

    times = []
    for _ in range(4):
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            command = [sys.executable, "-m", "daq", "schedule", "paper-campaign", "--out"]
            subprocess.run([*command, f"{folder}/c"], check=True, capture_output=True)
            times.append(time.perf_counter() - start)
    return statistics.median(times[1:])  # the first writes bytecode caches


def run() -> list[Result]:
    specs = load_schedule("paper-campaign").trials
    _trials(specs)  # compiles (or loads) the kernel
    kernel, loop, reference = [], [], []
    for _ in range(3):
        kernel.append(_trials(specs)[0])
        loop.append(_trials(specs, "loop")[0])
        reference.append(_python_control(specs))
    k, lp, ref = (statistics.median(v) for v in (kernel, loop, reference))
    ticks = sum(spec.loop_settings().ticks for spec in specs)
    rate = _throughput(SWEEP_TRIALS)
    help_s, dry_s = _startup("--help"), _startup("run", "--dry-run")
    campaign_s = _campaign_command()
    from benchmarks import kernel_sweep

    sweep = kernel_sweep.run()
    results = [
        Result("paper-campaign trials, kernel (recorded)", k, "s", f"{ticks} ticks"),
        Result("paper-campaign trials, timing loop (recorded)", lp, "s", "same run"),
        Result("python-control input_output_response, same loops", ref, "s", "reference"),
        Result("ratio: python-control / kernel trials", ref / k, "x", "target >= 20"),
        Result("ratio: loop / kernel trials", lp / k, "x", ""),
        Result("per tick, kernel trial (recording included)", k / ticks * 1e6, "us"),
        Result("10 s trials on two workers, recorded", rate, "trials/s", "target 2000"),
        Result("daq --help", help_s, "s", "target 0.3"),
        Result("daq run --dry-run", dry_s, "s", "target 0.5"),
        Result(
            "daq schedule paper-campaign, the whole command",
            campaign_s,
            "s",
            f"{campaign_s / dry_s:.2f}x daq run --dry-run (target <= 2x)",
        ),
        *sweep,
    ]
    return results
