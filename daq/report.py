"""``daq report``: one row per recording, in the format asked for."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from daq.errors import RecordingError
from daq.metrics import summary
from daq.recording.reader import load

if TYPE_CHECKING:
    import pandas as pd

FORMATS = ("table", "csv", "markdown", "json")


def find_recordings(paths: Iterable[Path]) -> list[Path]:
    """The recordings named, with folders expanded to the ``.mcap`` files below them."""
    found: list[Path] = []
    for path in paths:
        if path.is_dir():
            inside = sorted(path.rglob("*.mcap"))
            if not inside:
                raise RecordingError(path, "holds no .mcap recordings")
            found.extend(inside)
        elif path.exists():
            found.append(path)
        else:
            raise RecordingError(path, "no such recording or folder")
    return found


def report_frame(paths: Iterable[Path]) -> pd.DataFrame:
    import pandas as pd

    rows = [summary(load(path)) for path in find_recordings(paths)]
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class Column:
    """How a report column is shown to people: heading, format and alignment."""

    heading: str
    pattern: str = "{}"
    numeric: bool = False


SUMMARY_COLUMNS: dict[str, Column] = {
    "recording": Column("recording"),
    "controller": Column("controller"),
    "kp": Column("kp", "{:g}", True),
    "ki": Column("ki", "{:g}", True),
    "reference": Column("reference"),
    "duration_s": Column("dur s", "{:.1f}", True),
    "metric": Column("metric"),
    "yaw_error_deg": Column("yaw deg", "{:.2f}", True),
    "pitch_error_deg": Column("pitch deg", "{:.2f}", True),
    "samples": Column("samples", "{}", True),
    "saturation_share": Column("sat %", "{:.1f}", True),
    "overruns": Column("overruns", "{}", True),
    "exit_status": Column("status"),
}

PAPER_COLUMNS: dict[str, Column] = {
    "table": Column("table"),
    "kp": Column("kp", "{:g}", True),
    "duration_s": Column("dur s", "{:g}", True),
    "yaw_ours_deg": Column("yaw ours", "{:.2f}", True),
    "yaw_paper_deg": Column("yaw paper", "{:.2f}", True),
    "yaw_diff_deg": Column("yaw diff", "{:+.2f}", True),
    "pitch_ours_deg": Column("pitch ours", "{:.2f}", True),
    "pitch_paper_deg": Column("pitch paper", "{:.2f}", True),
    "pitch_diff_deg": Column("pitch diff", "{:+.2f}", True),
    "recording": Column("recording"),
}


def _cell(key: str, value: object, column: Column) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if key == "recording":
        return Path(str(value)).name
    if key == "saturation_share":
        value = 100 * float(value)  # type: ignore[arg-type]
    return column.pattern.format(value)


def jsonable(value: Any) -> Any:
    """``value`` with every NaN replaced by None, so that it is valid JSON."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {key: jsonable(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(item) for item in value]
    return value


def render(frame: pd.DataFrame, fmt: str, columns: dict[str, Column] = SUMMARY_COLUMNS) -> str:
    """The report as text: ``table`` and ``markdown`` for people, ``csv`` and ``json`` (every
    column, full precision, NaN as null) for programs."""
    if fmt == "json":
        return json.dumps(jsonable(frame.to_dict(orient="records")), indent=2)
    if fmt == "csv":
        return str(frame.to_csv(index=False)).rstrip("\n")
    keys = [key for key in columns if key in frame.columns]
    headings = [columns[key].heading for key in keys]
    rows = [
        [_cell(key, value, columns[key]) for key, value in zip(keys, record, strict=True)]
        for record in frame.loc[:, keys].itertuples(index=False)
    ]
    if fmt == "markdown":
        lines = ["| " + " | ".join(headings) + " |", "|" + "|".join("---" for _ in headings) + "|"]
        return "\n".join(lines + ["| " + " | ".join(cells) + " |" for cells in rows])
    if fmt == "table":
        widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(headings)]

        def line(cells: list[str]) -> str:
            aligned = (
                cell.rjust(width) if columns[key].numeric else cell.ljust(width)
                for cell, width, key in zip(cells, widths, keys, strict=True)
            )
            return "  ".join(aligned).rstrip()

        return "\n".join([line(headings), line(["-" * w for w in widths]), *map(line, rows)])
    raise ValueError(f"unknown report format {fmt!r}")
