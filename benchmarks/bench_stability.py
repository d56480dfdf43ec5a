"""How long ``daq stability`` takes: β for one gain, and a K_P limit search.

Targets (the issue): about a second for one β, about ten for a limit search.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace

from benchmarks import Result
from controllers import ControllerSettings
from controllers.stability import UncertaintyWeight, analyse, kp_limit

PAPER_WEIGHT = UncertaintyWeight(0.1, 1.5, 0.1)
COLD = """
import time
start = time.perf_counter()
from controllers import ControllerSettings
from controllers.stability import UncertaintyWeight, analyse
analyse(ControllerSettings(kp=2.0, ki=1.5), UncertaintyWeight(0.1, 1.5, 0.1))
print(time.perf_counter() - start)
"""


def seconds(work: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``repeats`` runs."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run() -> list[Result]:
    settings = ControllerSettings(kp=2.0, ki=1.5)
    cold = subprocess.run(
        [sys.executable, "-c", COLD], capture_output=True, text=True, check=True
    ).stdout
    analyse(settings)  # compile the LMIs once, as every later call in a process reuses them
    analyse(settings, PAPER_WEIGHT)
    return [
        Result(
            "beta, one gain, fresh process",
            float(cold),
            "s",
            "imports cvxpy, compiles the LMI; with dynamics",
        ),
        Result("beta, one gain, saturation only", seconds(lambda: analyse(settings), 5), "s"),
        Result(
            "beta, one gain, with dynamics",
            seconds(lambda: analyse(settings, PAPER_WEIGHT), 5),
            "s",
        ),
        Result(
            "beta, one gain, sampled + 1-tick delay, dynamics",
            seconds(lambda: analyse(replace(settings, kp=0.3), PAPER_WEIGHT, "discrete+delay"), 3),
            "s",
        ),
        Result(
            "K_P limit search, with dynamics",
            seconds(lambda: kp_limit(settings, PAPER_WEIGHT), 3),
            "s",
            "0.01..100, to 1e-5",
        ),
        Result(
            "K_P limit search, saturation only",
            seconds(lambda: kp_limit(settings), 3),
            "s",
            "no finite limit: the whole grid",
        ),
        Result(
            "K_P limit search, sampled + 1-tick delay, dynamics",
            seconds(lambda: kp_limit(settings, PAPER_WEIGHT, "discrete+delay"), 3),
            "s",
        ),
    ]
