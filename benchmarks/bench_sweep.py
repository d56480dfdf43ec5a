"""Sweeps on Dask: scaling from one worker to two, time inside trials, an external scheduler.

python -m benchmarks sweep

* **Scaling**: the same 40 ten-second trials on a local cluster of 1, then 2 worker
  processes (one thread each); trials per second from the first submission to the last
  row (cluster start-up excluded, reported apart).
* **Overhead**: 200 ten-second trials on 2 workers. Worker time is workers × the sweep's
  wall time (submission to last row); inside trials is the sum of each trial's own wall
  time on its worker (``trial_wall_s``: ``run_trial`` only), and, separately, of each task
  (``task_wall_s``: also building the spec, reading the recording back and scoring it).
  What is left is scheduling, serialisation, writing parts and idle workers.
* **External scheduler**: ``dask scheduler`` and ``dask worker`` started here as separate
  processes on 127.0.0.1, the scaling sweep sent to them by address; the table must equal
  the local cluster's.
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
from daq.sweep import DaskExecutor, SweepSummary, load_sweep, parse_plan, run_sweep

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
def local_client(workers: int) -> Iterator[tuple[Any, float]]:
    from distributed import Client, LocalCluster

    started = time.perf_counter()
    cluster = LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0"
    )
    client = Client(cluster)
    client.wait_for_workers(workers)
    try:
        yield client, time.perf_counter() - started
    finally:
        client.close()
        cluster.close()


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
                # Warm the workers (imports) so both runs measure steady state.
                client.run(lambda: __import__("daq.sweep") and __import__("daq.trial"))
                summary = _sweep(client, SCALING_KP, folder, f"scaling{workers}")
            rates[workers] = summary.ran / summary.wall_s
            results.append(
                Result(
                    f"{summary.ran} ten-second trials, {workers} worker(s)",
                    rates[workers],
                    "trials/s",
                    f"cluster start {startup:.1f} s",
                )
            )
        results.append(
            Result("scaling, 2 workers / 1 worker", rates[2] / rates[1], "x", "target >= 1.8")
        )

        with local_client(2) as (client, _):
            summary = _sweep(client, OVERHEAD_KP, folder, "overhead")
        worker_s = 2 * summary.wall_s
        results.append(
            Result(f"{summary.ran} ten-second trials on 2 workers, wall", summary.wall_s, "s")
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
            Result(
                "worker time inside tasks (trial + read back + score)",
                100 * summary.task_s / worker_s,
                "%",
            )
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
