"""Memory over a long real-time trial: resident memory at the start, every minute, at the end.

python -m benchmarks memory          (one hour at 500 Hz; DAQ_BENCH_MEMORY_S=300 for 5 min,
                                      DAQ_BENCH_MEMORY_EVERY_S to sample more often)

``daq run --realtime --rate 500`` on the simulated limb with full recording, in this
process; a subscriber reads the resident set size (``/proc/self/statm``) at the first tick,
then every minute of trial time, then after the recording is closed. A flat curve means no
per-tick growth: chunks are written out every second, nothing is kept per sample.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from benchmarks import Result
from daq.core.samples import Outcome, TickSample
from daq.trial.spec import TrialSpec, run_trial

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    with open("/proc/self/statm", encoding="ascii") as statm:
        return int(statm.read().split()[1]) * PAGE / 2**20


class MemoryCurve:
    def __init__(self, every_s: float) -> None:
        self.every_s = every_s
        self.curve: list[tuple[float, float]] = []
        self._next = 0.0

    def start(self, info: dict[str, Any]) -> None:
        pass

    def sample(self, sample: TickSample) -> None:
        if sample.time_s >= self._next:
            self.curve.append((sample.time_s, rss_mb()))
            self._next += self.every_s

    def event(self, time_s: float, kind: str, message: str) -> None:
        pass

    def stop(self, outcome: Outcome) -> None:
        pass


def run() -> list[Result]:
    duration = float(os.environ.get("DAQ_BENCH_MEMORY_S", "3600"))
    every = float(os.environ.get("DAQ_BENCH_MEMORY_EVERY_S", "60"))
    curve = MemoryCurve(every)
    with tempfile.TemporaryDirectory() as folder:
        spec = TrialSpec(reference="figure8", rate_hz=500.0, duration_s=duration, realtime=True)
        result = run_trial(spec, Path(folder) / "long.mcap", subscribers=[curve])
        end = rss_mb()
        size = (Path(folder) / "long.mcap").stat().st_size / 2**20
    start = curve.curve[0][1]
    points = ", ".join(f"{t / 60:.0f} min {mb:.1f}" for t, mb in curve.curve)
    return [
        Result(f"RSS at the first tick ({duration:g} s trial, 500 Hz)", start, "MB"),
        Result("RSS after the recording is closed", end, "MB"),
        Result("largest RSS during the trial", max(mb for _, mb in curve.curve), "MB"),
        Result("growth, first tick to end", end - start, "MB", points),
        Result("recording size", size, "MB", f"{result.outcome.ticks} ticks"),
        Result("skipped ticks", result.outcome.overruns, "ticks"),
    ]
