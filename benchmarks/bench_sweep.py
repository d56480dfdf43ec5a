"""Sweeps on Dask: scaling from one worker to two, time inside trials, an external scheduler.

python -m benchmarks sweep

* **Scaling**: the same 40 ten-second trials on a local cluster of 1, then 2 worker
  processes (one thread each), set up as ``daq sweep`` sets up its own (``DASK_CONFIG``);
  trials per second from the first submission to the last row. Cluster start-up and the
  sweep's start-up (each worker preloaded with the trial stack by a worker plugin, before
  the first submission) are excluded and reported apart.
* **Overhead**: 200 ten-second trials on 2 workers. Worker time is workers × the sweep's
  wall time (submission to last row); inside trials is the sum of each trial's own wall
  time on its worker (``trial_wall_s``: ``run_trial`` only), and, separately, of each task
  (``task_wall_s``: also writing the limb file if any and scoring the trial from memory).
  What is left is scheduling, serialisation, writing parts and idle workers. The share is
  also given with the start-up counted as worker time outside trials.
* **Idle cost of Dask**: CPU time a second of an idle local cluster, in this process
  (scheduler and client) and in a worker, at Dask's defaults and with ``DASK_CONFIG``.
* **External scheduler**: ``dask scheduler`` and ``dask worker`` started here as separate
  processes on 127.0.0.1 (Dask's defaults), the scaling sweep sent to them by address; the
  table must equal the local cluster's.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from benchmarks import Result
from daq.campaign.sweep import (
    DASK_CONFIG,
    DaskExecutor,
    SweepSummary,
    load_sweep,
    parse_plan,
    run_sweep,
)

PLAN = """
[trial]
controller = "svd-hanus"
reference = "figure8"
duration_s = 10
[grid]
kp = {kp}
ki = [0.5, 1.5, 3.0, 4.0]
[stability]
beta = "off"
"""
SCALING_KP = [0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]  # 40 trials
OVERHEAD_KP = [0.2 + 0.1 * i for i in range(50)]  # 200 trials


@contextmanager
def local_client(workers: int, config: dict[str, Any] = DASK_CONFIG) -> Iterator[tuple[Any, float]]:
    import dask
    from distributed import Client, LocalCluster

    started = time.perf_counter()
    with dask.config.set(config):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address="127.0.0.1:0",
            host="127.0.0.1",
        )
        client = Client(cluster)
        client.wait_for_workers(workers)
        try:
            yield client, time.perf_counter() - started
        finally:
            client.close()
            cluster.close()


def _cpu_s() -> float:
    import psutil

    times = psutil.Process().cpu_times()
    return float(times.user + times.system)


def idle_cost(config: dict[str, Any], seconds: float = 5.0) -> tuple[float, float]:
    """CPU ms a second of an idle 1-worker local cluster: (this process, the worker)."""
    with local_client(1, config) as (client, _):
        client.run(_cpu_s)
        time.sleep(1.0)
        here, (there,) = _cpu_s(), client.run(_cpu_s).values()
        started = time.monotonic()
        time.sleep(seconds)
        elapsed = time.monotonic() - started
        here_after, (there_after,) = _cpu_s(), client.run(_cpu_s).values()
    return 1e3 * (here_after - here) / elapsed, 1e3 * (there_after - there) / elapsed


def _sweep(client: Any, kp: list[float], folder: Path, name: str) -> SweepSummary:
    plan = parse_plan(PLAN.format(kp=json.dumps(kp)), name, f"{name}.toml")
    return run_sweep(plan, folder / name, DaskExecutor(client))


def _timing(frame: Any) -> Any:
    return frame.drop(columns=["trial_wall_s", "task_wall_s", "worker"])


def run() -> list[Result]:
    import logging

    logging.getLogger("distributed").setLevel(logging.ERROR)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rates = {}
        for workers in (1, 2):
            with local_client(workers) as (client, startup):
                summary = _sweep(client, SCALING_KP, folder, f"scaling{workers}")
            rates[workers] = summary.ran / summary.wall_s
            results.append(
                Result(
                    f"{summary.ran} ten-second trials, {workers} worker(s)",
                    rates[workers],
                    "trials/s",
                    f"cluster start {startup:.1f} s, preload {summary.startup_s:.1f} s",
                )
            )
        results.append(
            Result("scaling, 2 workers / 1 worker", rates[2] / rates[1], "x", "target >= 1.8")
        )

        with local_client(2) as (client, startup):
            summary = _sweep(client, OVERHEAD_KP, folder, "overhead")
        worker_s = 2 * summary.wall_s
        results.append(
            Result(
                f"{summary.ran} ten-second trials on 2 workers, wall",
                summary.wall_s,
                "s",
                f"cluster start {startup:.1f} s, preload {summary.startup_s:.1f} s",
            )
        )
        results.append(
            Result(
                "worker time inside run_trial",
                100 * summary.trial_s / worker_s,
                "%",
                "target >= 90",
            )
        )
        results.append(
            Result("worker time inside tasks (trial + score)", 100 * summary.task_s / worker_s, "%")
        )
        results.append(
            Result(
                "inside run_trial, the preload counted as outside",
                100 * summary.trial_s / (2 * (summary.wall_s + summary.startup_s)),
                "%",
            )
        )
        frame = load_sweep(folder / "overhead")
        outside = (frame["task_wall_s"] - frame["trial_wall_s"]).median()
        results.append(Result("per task outside run_trial, median", 1e3 * outside, "ms"))
        for name, config in (("Dask's defaults", {}), ("DASK_CONFIG", DASK_CONFIG)):
            here, worker = idle_cost(config)
            results.append(
                Result(f"idle cluster CPU, {name}", here, "ms/s", f"a worker: {worker:.1f} ms/s")
            )

        local = load_sweep(folder / "scaling2")
        with external_cluster(folder) as address:
            from distributed import Client

            with Client(address) as client:
                summary = _sweep(client, SCALING_KP, folder, "external")
        same = _timing(load_sweep(folder / "external")).equals(_timing(local))
        results.append(
            Result(
                "external scheduler + 1 worker process",
                summary.ran / summary.wall_s,
                "trials/s",
                f"table equal to the local one: {same}",
            )
        )
    return results


@contextmanager
def external_cluster(folder: Path) -> Iterator[str]:
    dask = str(Path(sys.executable).with_name("dask"))
    scheduler_file = folder / "scheduler.json"
    quiet: dict[str, Any] = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    processes = [
        subprocess.Popen(
            [
                dask,
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--dashboard-address",
                "127.0.0.1:0",
                "--scheduler-file",
                str(scheduler_file),
            ],
            **quiet,
        )
    ]
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists():
            if time.monotonic() > deadline:
                raise RuntimeError("dask scheduler did not start")
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        processes.append(
            subprocess.Popen(
                [
                    dask,
                    "worker",
                    address,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                ],
                **quiet,
            )
        )
        from distributed import Client

        with Client(address) as client:
            client.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for process in reversed(processes):
            process.terminate()
            process.wait(timeout=30)
