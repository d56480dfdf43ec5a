"""A sweep of 10,000 ten-second trials on two Dask workers, beside the old per-point path.

Part of ``python -m benchmarks kernel`` (:mod:`benchmarks.bench_kernel`):

* **the sweep**: ``run_sweep`` of a 10,000-point plan (K_P × K_I × 50 noise seeds, ten
  seconds of figure eight each, svd-hanus) on a local cluster of two worker processes set
  up as ``daq sweep`` sets up its own, each worker preloaded (the kernel compiled or loaded
  from numba's cache) before the first submission. Trials per second from the first
  submission to the last row written, and with the client's check of every point counted
  too;
* **the same-run reference**: the first points of the same plan on the same cluster
  through the same engine and store, each point a task as before batches and array
  scoring: its trial recorded to a scratch MCAP with an in-memory collector listening
  sample by sample, and scored from the collector's frame (the old ``run_point``);
* the two tables for those points must be equal (1e-9 for floats);
* the kernel alone: ``run_kernel`` on one 1,000,000-tick trial, per tick.
"""

from __future__ import annotations

import json
import math
import os
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from benchmarks import Result
from daq.campaign import engine, jobs
from daq.campaign.executors import DaskExecutor
from daq.campaign.gridplan import SweepPlan, checked_points, parse_plan
from daq.campaign.jobs import PointBatch, Task
from daq.campaign.sweep import load_sweep, run_sweep
from daq.campaign.table import TableStore

POINTS_KP = [round(0.2 + 0.08 * i, 2) for i in range(50)]
PLAN = """
[trial]
controller = "svd-hanus"
reference = "figure8"
duration_s = 10
[grid]
kp = {kp}
ki = [0.5, 1.5, 3.0, 4.0]
[random]
samples = {samples}
seed = {{ integers = [0, 1000000] }}
[stability]
beta = "off"
"""
TIMING = ["trial_wall_s", "task_wall_s", "worker"]


def plan(samples: int) -> SweepPlan:
    text = PLAN.format(kp=json.dumps(POINTS_KP), samples=samples)
    return parse_plan(text, "kernel-sweep", "kernel-sweep.toml")


def old_run_point(task: Task) -> dict[str, Any]:
    """The per-point path before array scoring, as ``run_point`` ran it: the trial recorded
    to a scratch file, a ``MemoryRecording`` given every sample, scored from its frame."""
    from daq.recording.memory import MemoryRecording
    from daq.trial.spec import run_trial

    started = time.perf_counter()
    point = task.point
    row: dict[str, Any] = {
        "point": point.index,
        "point_id": point.point_id,
        "draw": point.draw,
        **point.values,
        "controller_key": jobs.controller_key(point.settings),
    }
    stem = f"old-{point.index:06d}-{threading.get_ident()}"
    path = jobs.scratch_folder() / f"{stem}.mcap"
    collector = MemoryRecording()
    trial_started = time.perf_counter()
    result = run_trial(task.spec, path, subscribers=[collector])
    trial_s = time.perf_counter() - trial_started
    path.unlink(missing_ok=True)
    row |= jobs._metrics(collector)
    row["outcome"], row["reason"] = result.outcome.exit_status, result.outcome.reason
    row["trial_wall_s"] = trial_s
    row["task_wall_s"] = time.perf_counter() - started
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


class OldPathStore(TableStore):
    """The same store, each point its own task run by :func:`old_run_point`."""

    def open(self, executor: Any, *, resume: bool, keep_recordings: bool) -> list[Any]:
        work = super().open(executor, resume=resume, keep_recordings=keep_recordings)
        flat: list[Any] = []
        for item in work:
            flat.extend(item.tasks if isinstance(item, PointBatch) else [item])
        return flat

    def start(self, work: Any, in_process: bool) -> tuple[Any, Any]:
        return old_run_point, work


def _old_sweep(points: SweepPlan, out: Path, executor: DaskExecutor) -> float:
    progress = engine.Progress(total=points.size)
    store = OldPathStore(points, out, progress)
    work = store.open(executor, resume=False, keep_recordings=False)
    store.warm(executor, work)
    engine.run(work, store, executor, progress)
    return store.summary().ran / store.summary().wall_s


def _equal(fast: Any, old: Any) -> bool:
    fast, old = fast.drop(columns=TIMING), old.drop(columns=TIMING)
    if list(fast.columns) != list(old.columns) or len(fast) != len(old):
        return False
    for name in fast.columns:
        for a, b in zip(fast[name], old[name], strict=True):
            if isinstance(b, float):
                if not (math.isclose(a, b, rel_tol=0, abs_tol=1e-9) or (a != a and b != b)):
                    return False
            elif a != b:
                return False
    return True


def _kernel_per_tick(ticks: int = 1_000_000) -> float:
    from daq.sim.batch import run_kernel
    from daq.trial.engine import _pieces
    from daq.trial.spec import TrialSpec

    spec = TrialSpec(reference="figure8", duration_s=ticks / 100.0, kp=1.0, seed=1)
    p = _pieces(spec)
    args = (p.params, p.faults, spec.seed, p.law, p.table, p.checks)
    run_kernel(*args, rate_hz=spec.rate_hz, ticks=10)
    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        run_kernel(*args, rate_hz=spec.rate_hz, ticks=p.ticks)
        best = min(best, time.perf_counter() - start)
    return best / p.ticks


def run(samples: int = 50, reference_points: int = 400) -> list[Result]:
    import logging

    from benchmarks.bench_sweep import local_client

    logging.getLogger("distributed").setLevel(logging.ERROR)
    started = time.perf_counter()
    whole = plan(samples)
    from dataclasses import replace

    whole = replace(whole, trials=checked_points(whole, max_trials=whole.size))
    check_s = time.perf_counter() - started
    assert whole.trials is not None
    first = replace(whole, trials=whole.trials[:reference_points])
    results = []
    with tempfile.TemporaryDirectory() as tmp, local_client(2) as (client, startup):
        folder = Path(tmp)
        executor = DaskExecutor(client)
        summary = run_sweep(whole, folder / "fast", executor, batch_rows=2048)
        rate = summary.ran / summary.wall_s
        old_rate = _old_sweep(first, folder / "old", DaskExecutor(client))
        fast = load_sweep(folder / "fast").iloc[:reference_points].reset_index(drop=True)
        old = load_sweep(folder / "old")
        same = _equal(fast, old)
        per_task = (fast["task_wall_s"]).median()
    results += [
        Result(
            f"sweep of {summary.ran} ten-second trials, 2 workers",
            rate,
            "trials/s",
            f"target 2000; first submission to last row; {summary.failed} failed; "
            f"preload {summary.startup_s:.1f} s, cluster {startup:.1f} s",
        ),
        Result(
            "  the same, the client's check of each point counted",
            summary.ran / (summary.wall_s + check_s),
            "trials/s",
            f"check {1e3 * check_s / whole.size:.2f} ms a point",
        ),
        Result(
            f"old per-point path, first {reference_points} points, same cluster",
            old_rate,
            "trials/s",
            "recorded to scratch, scored from a MemoryRecording",
        ),
        Result("ratio: sweep / old per-point path", rate / old_rate, "x", f"tables equal: {same}"),
        Result("per point on a worker, median", 1e3 * per_task, "ms", "task_wall_s"),
        Result("kernel alone, 1,000,000-tick trial", 1e9 * _kernel_per_tick(), "ns/tick"),
    ]
    return results


if __name__ == "__main__":
    import sys

    samples = int(sys.argv[1]) if len(sys.argv) > 1 else 50
    for result in run(samples, min(400, 200 * samples)):
        print(f"{result.name:<56} {result.value:>10.4g} {result.unit}  ({result.note})")
