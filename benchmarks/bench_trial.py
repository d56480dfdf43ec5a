"""The core's speed: a 60 s simulated trial, and what each tick spends on what.

python -m benchmarks trial
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import Result
from controllers import make_controller
from daq.core.samples import Outcome, TickSample
from daq.recording.reader import load
from daq.recording.schema import encode_sample
from daq.recording.writer import McapRecorder
from daq.trial.spec import TrialSpec, run_trial

N_SAMPLES = 60_000


def _sample(k: int) -> TickSample:
    t = k / 100.0
    return TickSample(k, t, 0.0, 1.0, 2.0, 1.1, 2.1, t, k, 0.1, 0.2, 0.1, 0.2, False, 0)


def _per_sample(fn: object, samples: list[TickSample]) -> float:
    start = time.perf_counter()
    for s in samples:
        fn(s)  # type: ignore[operator]
    return (time.perf_counter() - start) / len(samples)


def run() -> list[Result]:
    results = []
    with tempfile.TemporaryDirectory() as folder:
        walls = []
        for repeat in range(3):
            path = Path(folder) / f"trial{repeat}.mcap"
            start = time.perf_counter()
            run_trial(TrialSpec(controller="svd-hanus", reference="figure8", duration_s=60.0), path)
            walls.append(time.perf_counter() - start)
        results.append(
            Result(
                "60 s svd-hanus figure8 trial, wall time",
                statistics.median(walls),
                "s",
                "median of 3",
            )
        )
        start = time.perf_counter()
        frame = load(path)
        results.append(
            Result(f"daq.load of {len(frame)} samples", time.perf_counter() - start, "s")
        )

        samples = [_sample(k) for k in range(N_SAMPLES)]
        encode = _per_sample(encode_sample, samples)
        recorder = McapRecorder(Path(folder) / "bench.mcap")
        recorder.start({"spec": {}})
        record = _per_sample(recorder.sample, samples)
        recorder.stop(Outcome("success", "bench", N_SAMPLES, 0, 0.0, samples[-1].time_s))
        size = (Path(folder) / "bench.mcap").stat().st_size
    results.append(Result("recording: encode one sample (CDR)", encode * 1e6, "us"))
    results.append(Result("recording: one sample, encode + write + flushes", record * 1e6, "us"))
    results.append(Result("recording: bytes per sample on disk (zstd)", size / N_SAMPLES, "B"))

    ctrl = make_controller("svd-hanus")
    r, y = np.array([30.0, 10.0]), np.zeros(2)
    start = time.perf_counter()
    for _ in range(N_SAMPLES):
        cmd = ctrl.compute(r, y)
        ctrl.update(cmd.proposed)
    results.append(
        Result("svd-hanus compute + update", (time.perf_counter() - start) / N_SAMPLES * 1e6, "us")
    )

    # The simulated limb's own cost per tick is in bench_sim.
    return results
