"""Strict reader for the small numeric CSV files the harness takes in.

Command files, the lab's logs and the babble inputs are all numeric CSVs, with or without
one header line. Every reader takes them by the same rule (:func:`read_numeric_csv`), so a
file that one command accepts, another accepts too. Errors name the file and the line, so a
bad file costs one glance.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from daq.core.errors import InputFileError


def read_numeric_csv(
    path: Path | str,
    columns: tuple[str, ...],
    *,
    increasing_first_column: bool = True,
    limits: Mapping[str, float] | None = None,
) -> NDArray[np.float64]:
    """Rows of ``len(columns)`` finite numbers; the first column strictly increasing; each
    column named in ``limits`` within ± its limit.

    The first line is a header if none of its cells is a number (whatever the names: the
    lab's files and ours name columns differently); it must have ``len(columns)`` cells.
    A line of text anywhere else is an error. Blank lines and lines starting with ``#`` are
    skipped.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(path, "no such file") from None
    except IsADirectoryError:
        raise InputFileError(path, "is a folder, not a CSV file") from None
    except UnicodeDecodeError:
        raise InputFileError(path, "is not a text file") from None
    except OSError as exc:
        raise InputFileError(path, f"cannot be read ({exc.strerror})") from None

    rows: list[list[float]] = []
    width = len(columns)
    previous = -math.inf
    seen_header = False
    bounds = dict(limits or {})
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = [cell.strip() for cell in line.split(",")]
        if not rows and not seen_header and not any(_is_number(cell) for cell in cells):
            seen_header = True
            if len(cells) != width:
                raise InputFileError(
                    path,
                    f"the header has {len(cells)} columns, expected {width} ({','.join(columns)})",
                    line=number,
                )
            continue
        if len(cells) != width:
            raise InputFileError(
                path,
                f"expected {width} columns ({','.join(columns)}), found {len(cells)}",
                line=number,
            )
        values: list[float] = []
        for name, cell in zip(columns, cells, strict=True):
            try:
                value = float(cell)
            except ValueError:
                raise InputFileError(
                    path, f"{name} is not a number: {cell!r}", line=number
                ) from None
            if not math.isfinite(value):
                raise InputFileError(path, f"{name} is not finite: {cell!r}", line=number)
            if name in bounds and abs(value) > bounds[name]:
                raise InputFileError(
                    path, f"{name} {value:g} is beyond ±{bounds[name]:g}", line=number
                )
            values.append(value)
        if increasing_first_column:
            if values[0] <= previous:
                raise InputFileError(
                    path,
                    f"{columns[0]} must increase: {values[0]:g} follows {previous:g}",
                    line=number,
                )
            previous = values[0]
        rows.append(values)
    if not rows:
        raise InputFileError(path, "has no data rows")
    return np.array(rows, dtype=float)


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True
