"""On-demand speed and memory benchmarks. ``python -m benchmarks [NAME ...]`` runs them.

Each ``bench_<name>.py`` module has ``run() -> list[Result]``. Results are printed with the
machine, the date and the load average (before the run and after each benchmark), because
a figure without them means nothing on a shared machine: compare ratios measured in one
run, not absolute times across runs.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
from dataclasses import dataclass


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
