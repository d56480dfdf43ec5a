"""``daq report``: one row per recording, in the format asked for."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from daq.errors import RecordingError
from daq.metrics import summary
from daq.recording.reader import load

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
    rows = [summary(load(path)) for path in find_recordings(paths)]
    return pd.DataFrame(rows)


# Column, heading and format of the human-readable table.
DISPLAY_COLUMNS: dict[str, tuple[str, str]] = {
    "recording": ("recording", "{}"),
    "controller": ("controller", "{}"),
    "kp": ("kp", "{:g}"),
    "ki": ("ki", "{:g}"),
    "reference": ("reference", "{}"),
    "duration_s": ("dur s", "{:.1f}"),
    "metric": ("metric", "{}"),
    "yaw_error_deg": ("yaw deg", "{:.2f}"),
    "pitch_error_deg": ("pitch deg", "{:.2f}"),
    "samples": ("samples", "{}"),
    "saturation_share": ("sat %", "{:.1%}"),
    "overruns": ("overruns", "{}"),
    "exit_status": ("status", "{}"),
}


def _cell(value: object, pattern: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    text = pattern.format(value)
    return text[:-1] if pattern == "{:.1%}" else text


def render(frame: pd.DataFrame, fmt: str) -> str:
    """The report as text; ``table`` is for people, the others for programs."""
    if fmt == "json":
        records = frame.to_dict(orient="records")
        return json.dumps(
            [
                {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
                for r in records
            ],
            indent=2,
        )
    if fmt == "csv":
        return str(frame.to_csv(index=False)).rstrip("\n")
    columns = [c for c in DISPLAY_COLUMNS if c in frame.columns]
    headings = [DISPLAY_COLUMNS[c][0] for c in columns]
    rows = []
    for record in frame.loc[:, columns].itertuples(index=False):
        cells = [_cell(v, DISPLAY_COLUMNS[c][1]) for c, v in zip(columns, record, strict=True)]
        if "recording" in columns:
            cells[0] = Path(cells[0]).name
        rows.append(cells)
    if fmt == "markdown":
        lines = ["| " + " | ".join(headings) + " |", "|" + "|".join("---" for _ in headings) + "|"]
        lines += ["| " + " | ".join(cells) + " |" for cells in rows]
        return "\n".join(lines)
    if fmt == "table":
        widths = [
            max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
            for i, h in enumerate(headings)
        ]
        numeric = [DISPLAY_COLUMNS[c][1] != "{}" or c in ("samples", "overruns") for c in columns]

        def line(cells: list[str]) -> str:
            return "  ".join(
                cell.rjust(w) if num else cell.ljust(w)
                for cell, w, num in zip(cells, widths, numeric, strict=True)
            ).rstrip()

        return "\n".join([line(headings), line(["-" * w for w in widths]), *map(line, rows)])
    raise ValueError(f"unknown report format {fmt!r}")
