"""Start-up: how long the commands a user types first take, each in a fresh process.

python -m benchmarks startup

Median of several runs of each command (``DAQ_BENCH_REPEATS``, 5 by default), beside the
floor in the same run: a bare interpreter, and the imports no command can avoid (typer and
numpy for the CLI; cvxpy, which the stability LMIs need, for ``daq stability``). Bytecode
caches are on, as an installed package has them (``PYTHONDONTWRITEBYTECODE`` is dropped for
these processes), and each command runs once uncounted first, to write them.

``DAQ_BENCH_BASELINE=DIR`` (a checkout of another commit) also times ``daq --help`` and
``daq run --dry-run`` from that tree, each run alternating with this tree's, so the two
are compared under the same load.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import Result

REPEATS = int(os.environ.get("DAQ_BENCH_REPEATS", "5"))
HERE = Path(__file__).resolve().parent.parent


def _environment(tree: Path | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    return env


def _once(args: list[str], folder: str, env: dict[str, str]) -> float:
    start = time.perf_counter()
    subprocess.run(
        args, check=True, cwd=folder, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    return time.perf_counter() - start


def _walls(args: list[str], trees: list[Path | None]) -> list[float]:
    """The median wall time of ``args`` run from each source tree (None: the installed
    one), the trees' runs alternating."""
    envs = [_environment(tree) for tree in trees]
    times: list[list[float]] = [[] for _ in trees]
    with tempfile.TemporaryDirectory() as folder:
        for env in envs:
            _once(args, folder, env)  # writes the bytecode caches; not counted
        for _ in range(REPEATS):
            for env, kept in zip(envs, times, strict=True):
                kept.append(_once(args, folder, env))
    return [statistics.median(kept) for kept in times]


def _wall(args: list[str]) -> float:
    return _walls(args, [None])[0]


def run() -> list[Result]:
    py = sys.executable
    daq = [py, "-m", "daq"]
    baseline = os.environ.get("DAQ_BENCH_BASELINE")
    results: list[Result] = []
    for name, args in (("daq --help", ["--help"]), ("daq run --dry-run", ["run", "--dry-run"])):
        if baseline:
            this, before = _walls([*daq, *args], [HERE, Path(baseline)])
            note = f"target 0.5; median of {REPEATS}, alternating with the baseline"
            results.append(Result(name, this, "s", note))
            results.append(Result(f"  baseline: {name}", before, "s", baseline))
        else:
            results.append(Result(name, _wall([*daq, *args]), "s", "target 0.5"))
    return [
        *results,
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
