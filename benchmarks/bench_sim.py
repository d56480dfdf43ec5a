"""The simulated limb's speed: one tick of the limb, a 60 s trial on it, and a model fit.

python -m benchmarks sim

The 60 s figure-eight trial of the README's first command runs on it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from benchmarks import Result
from daq.sim import model
from daq.sim.faults import Faults
from daq.sim.limb import SimulatedLimb
from daq.sim.params import LimbParams

TICKS = 20_000


def per_tick(faults: Faults | None = None) -> float:
    """Seconds per 100 Hz tick: advance, read, send, as the sim driver does."""
    limb = SimulatedLimb(LimbParams(), seed=1, faults=faults)
    commands = np.random.default_rng(0).uniform(-1, 1, (TICKS, 2))
    start = time.perf_counter()
    for k in range(TICKS):
        t = k * 0.01
        limb.advance(t)
        limb.latest()
        limb.send(t, commands[k])
    return (time.perf_counter() - start) / TICKS


def _per_call(fn: Callable[[], object], n: int = 20_000) -> float:
    """Microseconds per call, best of 5."""
    best = math.inf
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, time.perf_counter() - start)
    return best / n * 1e6


def _send_parts() -> list[Result]:
    """What ``SimulatedLimb.send`` spends a command on, beside the plain-float form of the
    same arithmetic (what a rewrite in floats would cost; not used by the limb)."""
    u = np.array([0.3, -0.2])
    limb = SimulatedLimb(LimbParams(), seed=1)

    def floats() -> list[float]:
        a, b = u.tolist()
        a, b = min(max(a, -1.0), 1.0), min(max(b, -1.0), 1.0)
        return [max(a, 0.0), max(-a, 0.0), max(b, 0.0), max(-b, 0.0)]

    def send() -> None:
        limb.send(0.0, u)  # queued, never advanced to: 100,000 small entries

    return [
        Result("limb.send, whole", _per_call(send), "us"),
        Result(
            "  of which np.clip(np.asarray(u))",
            _per_call(lambda: np.clip(np.asarray(u, dtype=float), -1.0, 1.0)),
            "us",
        ),
        Result("  of which model.coil_duties(u)", _per_call(lambda: model.coil_duties(u)), "us"),
        Result("  the same clip + duties in floats", _per_call(floats), "us", "reference"),
    ]


def run() -> list[Result]:
    results = [
        *_send_parts(),
        Result(
            "limb tick (advance + latest + send)", per_tick() * 1e6, "us", "100 Hz, 100 Hz sensor"
        ),
        Result(
            "limb tick with drop and delay-spike faults",
            per_tick(Faults(drop_probability=0.1, delay_spike_rate_hz=0.5)) * 1e6,
            "us",
        ),
    ]
    # The 60 s trial as a whole is in bench_trial.
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.1, 0.4, 150))
    commands = rng.uniform(-1, 1, (150, 2))
    out = np.arange(0.05, 30.0, 0.1)
    start = time.perf_counter()
    for _ in range(50):
        model.simulate(LimbParams(), times, commands, out)
    results.append(
        Result(
            "fitter's simulation of a 30 s run",
            (time.perf_counter() - start) / 50 * 1e3,
            "ms",
            "one objective evaluation per run",
        )
    )
    return results
