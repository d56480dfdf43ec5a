"""Strict reader for the small numeric CSV files the harness takes in.

Command files, the lab's logs and the babble inputs are all headerless (or one-header)
numeric CSVs. Errors name the file and the line, so a bad file costs one glance.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from daq.errors import InputFileError


def read_numeric_csv(
    path: Path | str,
    columns: tuple[str, ...],
    *,
    increasing_first_column: bool = True,
) -> NDArray[np.float64]:
    """Rows of ``len(columns)`` finite numbers; the first column strictly increasing.

    A first line equal to the column names (in any case) is taken as a header; blank lines
    and lines starting with ``#`` are skipped.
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
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = [cell.strip() for cell in line.split(",")]
        if not rows and [c.lower() for c in cells] == [c.lower() for c in columns]:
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
