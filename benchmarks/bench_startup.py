"""Start-up: how long the commands a user types first take, each in a fresh process.

python -m benchmarks startup

Median of several runs of each command, beside the floor in the same run: a bare
interpreter, and the imports no command can avoid (typer and numpy for the CLI; cvxpy,
which the stability LMIs need, for ``daq stability``).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time

from benchmarks import Result

REPEATS = 5


def _wall(args: list[str]) -> float:
    times = []
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(REPEATS):
            start = time.perf_counter()
            subprocess.run(
                args, check=True, cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def run() -> list[Result]:
    py = sys.executable
    daq = [py, "-m", "daq"]
    return [
        Result("daq --help", _wall([*daq, "--help"]), "s", "target 0.5"),
        Result("daq run --dry-run", _wall([*daq, "run", "--dry-run"]), "s", "target 0.5"),
        Result(
            "daq stability --kp 2 --ki 1.5 (one beta)",
            _wall([*daq, "stability", "--kp", "2", "--ki", "1.5"]),
            "s",
            "target 1.5",
        ),
        Result(
            "daq stability --kp 2 --dyn 0.1,1.5,0.1",
            _wall([*daq, "stability", "--kp", "2", "--dyn", "0.1,1.5,0.1"]),
            "s",
            "target 1.5",
        ),
        Result("  floor: python -c pass", _wall([py, "-c", "pass"]), "s", "reference"),
        Result("  floor: import typer, numpy", _wall([py, "-c", "import typer, numpy"]), "s"),
        Result("  floor: import cvxpy", _wall([py, "-c", "import cvxpy"]), "s"),
        Result(
            "  before: import control (python-control)",
            _wall([py, "-c", "import control"]),
            "s",
            "no longer on these paths",
        ),
    ]
