"""On-demand speed and memory benchmarks. ``python -m benchmarks [NAME ...]`` runs them,
``python -m benchmarks compare A B`` sets two result files side by side (``compare.py``).

Each ``bench_<name>.py`` module has ``run() -> list[Result]``. Results are printed with the
machine, the date and the load average (before the run and after each benchmark), because
a figure without them means nothing on a shared machine: compare ratios measured in one
run, not absolute times across runs. Each run of a benchmark is also written as one JSON
file under ``results/`` (:func:`write_result`: commit, machine, load, figures); a
benchmark whose record is richer than its printed figures writes its own
(``WRITES_ITS_OWN_RESULT``).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).parent / "results"
"""Where a benchmark's figures are written as JSON (``DAQ_BENCH_RESULTS`` names another)."""


@dataclass(frozen=True)
class Result:
    name: str
    value: float
    unit: str
    note: str = ""


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def load_average() -> str:
    """The machine's 1, 5 and 15 minute load averages, as ``uptime`` prints them."""
    try:
        one, five, fifteen = os.getloadavg()
    except OSError:
        return "load average unknown"
    return f"load average {one:.2f}, {five:.2f}, {fifteen:.2f}"


def header() -> str:
    return f"# {dt.datetime.now():%Y-%m-%d %H:%M} on {machine()}, {load_average()}"


def commit() -> str:
    """The checkout's commit, short; ``unknown`` outside git."""
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_result(benchmark: str, body: dict[str, Any], *, ran_at: str | None = None) -> Path:
    """``body`` as ``RESULTS/<benchmark>-<time>.json``, with the date, the machine, the
    load and the commit whose code ran (``ran_at``, taken when the run began: a long run's
    checkout may move on meanwhile)."""
    folder = Path(os.environ.get("DAQ_BENCH_RESULTS", RESULTS))
    folder.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now()
    record = {
        "benchmark": benchmark,
        "date": now.isoformat(timespec="seconds"),
        "machine": machine(),
        "load_after": load_average(),
        "commit": ran_at or commit(),
        **body,
    }
    path = folder / f"{benchmark}-{now:%Y%m%d-%H%M}.json"
    path.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    print(f"(written to {path})")
    return path
