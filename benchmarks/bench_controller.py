"""The controller's step: svd-hanus compute + update per tick, beside the textbook form.

python -m benchmarks controller

The reference is the same law written as it was before the fast path (all numpy: two
matrix products per compute, three per update, numpy saturation), run in the same process
on the same inputs. Both are measured saturated (the command beyond the limit, so Hanus
conditioning works every tick) and unsaturated.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from benchmarks import Result
from controllers import ControllerSettings, DiscretePI, make_controller

TICKS = 50_000
REPEATS = 5


def _textbook(ctrl: DiscretePI) -> Callable[[np.ndarray, np.ndarray], None]:
    a, b, c, d, h = ctrl.a, ctrl.b, ctrl.c, ctrl.d, ctrl.h
    assert h is not None
    limit = ctrl.settings.input_limit
    state = [np.zeros(2)]

    def step(r: np.ndarray, y: np.ndarray) -> None:
        error = r - y
        unsaturated = c @ state[0] + d @ error
        peak = float(np.max(np.abs(unsaturated)))
        applied = unsaturated if peak <= limit else unsaturated * (limit / peak)
        following = a @ state[0] + b @ error
        following += h @ (applied - unsaturated)
        state[0] = following

    return step


def _fast(ctrl: DiscretePI) -> Callable[[np.ndarray, np.ndarray], None]:
    def step(r: np.ndarray, y: np.ndarray) -> None:
        ctrl.update(ctrl.compute(r, y).proposed)

    return step


def _per_tick(step: Callable[[np.ndarray, np.ndarray], None], r: np.ndarray) -> float:
    y = np.zeros(2)
    best = float("inf")
    for _ in range(REPEATS):
        start = time.perf_counter()
        for _ in range(TICKS):
            step(r, y)
        best = min(best, (time.perf_counter() - start) / TICKS)
    return best * 1e6


def run() -> list[Result]:
    results = []
    for case, r in (("saturated", np.array([30.0, 10.0])), ("unsaturated", np.array([1e-3, 0]))):
        ctrl = make_controller(
            "svd-hanus", ControllerSettings(ki=0.0 if case == "unsaturated" else 1.5)
        )
        assert isinstance(ctrl, DiscretePI)
        fast = _per_tick(_fast(ctrl), r)
        textbook = _per_tick(_textbook(ctrl), r)
        results += [
            Result(f"svd-hanus compute + update, {case}", fast, "us", "target 5; best of 5"),
            Result(f"textbook numpy form, {case} (reference)", textbook, "us"),
        ]
    return results
