"""``python -m benchmarks compare A B``: two result files side by side, figures matched by
name, with the ratio B / A.

A result file is what :func:`benchmarks.write_result` wrote: the run's benchmark, date,
machine, load and commit, and its figures. Figures are named as the benchmark printed
them (a ``figures`` list of ``{name, value, unit}``), or, for a benchmark that writes a
record of its own (``soak``, ``ble``), by their place in it (``figures.samples_lost``,
``rows[3].latency_p99_ms``). Only ratios measured in the same run compare on a shared
machine; the header says each run's machine and load so that the reader can judge.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

ABOUT_THE_RUN = ("benchmark", "date", "machine", "load_after", "commit")
"""What a result file says about its run rather than measures."""


class ResultFileError(Exception):
    """A result file that cannot be read or holds no figures: one line, naming the file."""


def read(path: Path) -> dict[str, Any]:
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultFileError(f"{path}: no such result file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultFileError(f"{path}: cannot be read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ResultFileError(f"{path}: not JSON: {exc.msg} (line {exc.lineno})") from None
    if not isinstance(record, dict):
        raise ResultFileError(f"{path}: not a result file (a JSON object)")
    return record


def _leaves(value: Any, name: str, out: dict[str, tuple[float, str]]) -> None:
    if isinstance(value, bool):
        return
    if isinstance(value, int | float):
        out[name] = (float(value), "")
    elif isinstance(value, dict):
        for key, item in value.items():
            _leaves(item, f"{name}.{key}" if name else str(key), out)
    elif isinstance(value, list):
        for index, item in enumerate(value):
            _leaves(item, f"{name}[{index}]", out)


def figures(record: dict[str, Any]) -> dict[str, tuple[float, str]]:
    """Each figure of a result record by name: (value, unit)."""
    listed = record.get("figures")
    if isinstance(listed, list) and all(
        isinstance(f, dict) and {"name", "value"} <= f.keys() for f in listed
    ):
        return {
            str(f["name"]): (float(f["value"]), str(f.get("unit", "")))
            for f in listed
            if isinstance(f["value"], int | float) and not isinstance(f["value"], bool)
        }
    found: dict[str, tuple[float, str]] = {}
    _leaves({k: v for k, v in record.items() if k not in ABOUT_THE_RUN}, "", found)
    return found


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


def _ratio(a: float | None, b: float | None) -> str:
    if a is None or b is None:
        return "-"
    if a == 0:
        return "=" if b == 0 else "-"
    ratio = b / a
    return f"{ratio:.3g}×" if math.isfinite(ratio) else "-"


def side_by_side(a: Path, b: Path) -> list[str]:
    """The lines ``compare`` prints: each run, then one line per figure name in either."""
    first, second = read(a), read(b)
    fa, fb = figures(first), figures(second)
    if not fa and not fb:
        raise ResultFileError(f"{a} and {b}: neither holds a figure")
    lines = []
    for label, path, record in (("A", a, first), ("B", b, second)):
        about = ", ".join(str(record.get(k, "?")) for k in ABOUT_THE_RUN)
        lines.append(f"{label}: {path.name}: {about}")
    if first.get("benchmark") != second.get("benchmark"):
        lines.append("(different benchmarks: only the figures of the same name are matched)")
    names = list(fa) + [n for n in fb if n not in fa]
    width = max(len(n) for n in names)
    lines.append(f"{'figure':<{width}}  {'A':>12}  {'B':>12}  {'B / A':>8}  unit")
    for name in names:
        va, ua = fa.get(name, (None, ""))
        vb, ub = fb.get(name, (None, ""))
        lines.append(
            f"{name:<{width}}  {_number(va):>12}  {_number(vb):>12}  "
            f"{_ratio(va, vb):>8}  {ua or ub}"
        )
    return lines
