"""``daq report`` on a sweep folder: its table, a row per point, for people or programs.

The rows are those of :func:`daq.campaign.sweep.load_sweep` (read by the caller: the
campaign layer sits above this one), grouped by controller (in the order each first
appears) and in point order within a group. Each row gets a ``label`` naming its point by
its grid values and, when the plan draws more than once, its repetition: ``kp=0.5,ki=1.5-r2``
is the second draw (its seeds, plausible limbs, … are the random axes' columns).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.analysis.report import Column, render

if TYPE_CHECKING:
    import pandas as pd

LEADING: dict[str, Column] = {
    "point": Column("point", "{}", True),
    "label": Column("label"),
}
"""The columns before the swept axes."""

TRAILING: dict[str, Column] = {
    "controller": Column("controller"),
    "kp": Column("kp", "{:g}", True),
    "ki": Column("ki", "{:g}", True),
    "reference": Column("reference"),
    "ran_s": Column("dur s", "{:.1f}", True),
    "metric": Column("metric"),
    "yaw_error_deg": Column("yaw deg", "{:.2f}", True),
    "pitch_error_deg": Column("pitch deg", "{:.2f}", True),
    "saturation_share": Column("sat %", "{:.1f}", True),
    "overruns": Column("overruns", "{:.0f}", True),
    "beta": Column("β", "{:.2f}", True),
    "outcome": Column("status"),
}
"""The columns after the swept axes (an axis that is one of them is shown there)."""


def sweep_table(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` (a sweep's rows) with a ``label`` column, grouped by controller and in
    point order within a group; its manifest stays in ``attrs["sweep"]``."""
    manifest = frame.attrs.get("sweep", {})
    table = frame.copy()
    if table.empty:
        return table
    grid = [str(axis) for axis in manifest.get("grid_axes", []) if axis in table.columns]
    draws = int(manifest.get("plan", {}).get("samples", 0) or 0)
    table.insert(1, "label", [_label(record, grid, draws) for record in _records(table)])
    if "controller" in table.columns:
        controllers = table["controller"].astype(str)
        first = {name: index for index, name in reversed(list(enumerate(controllers)))}
        table["_group"] = [first[name] for name in controllers]
        table = table.sort_values(["_group", "point"], kind="stable").drop(columns="_group")
    return table.reset_index(drop=True)


def sweep_columns(table: pd.DataFrame) -> dict[str, Column]:
    """How ``table``'s columns are shown in a ``table`` or ``markdown``: the point, its
    label, every swept axis not shown later, then what ran and how it went."""
    import pandas as pd

    swept: dict[str, Column] = {}
    for axis in table.attrs.get("sweep", {}).get("axes", []):
        if axis in TRAILING or axis in LEADING or axis not in table.columns:
            continue
        column = table[axis]
        if pd.api.types.is_bool_dtype(column) or not pd.api.types.is_numeric_dtype(column):
            swept[axis] = Column(axis)
        elif pd.api.types.is_integer_dtype(column):
            swept[axis] = Column(axis, "{}", True)
        else:
            swept[axis] = Column(axis, "{:g}", True)
    return LEADING | swept | TRAILING


def render_sweep(table: pd.DataFrame, fmt: str) -> str:
    """A sweep's table (:func:`sweep_table`) as text: ``table`` and ``markdown`` show
    :func:`sweep_columns`, a blank line between controllers in a ``table``; ``csv`` and
    ``json`` hold every column at full precision."""
    return render(table, fmt, sweep_columns(table), break_on="controller")


def not_completed(table: pd.DataFrame) -> str:
    """How many points did not complete, and the first one's reason; empty if all did."""
    if table.empty or "outcome" not in table.columns:
        return ""
    failed = table[table["outcome"] != "success"]
    if failed.empty:
        return ""
    first = failed.iloc[0]
    return (
        f"{len(failed)} of {len(table)} points did not complete (status in the table); "
        f"the first, point {first['point']} ({first['label']}): {first['outcome']}: "
        f"{first.get('reason', '')}"
    )


def _records(table: pd.DataFrame) -> list[dict[str, Any]]:
    return [{str(key): value for key, value in row.items()} for row in table.to_dict("records")]


def _label(record: dict[str, Any], grid: list[str], draws: int) -> str:
    """``kp=0.5,ki=1.5``, with ``-rN`` for the Nth draw of a plan that draws more than once."""
    base = ",".join(f"{axis}={_short(record.get(axis))}" for axis in grid)
    if draws > 1:
        repetition = f"r{int(record.get('draw', 0)) + 1}"
        return f"{base}-{repetition}" if base else repetition
    return base or f"point {record.get('point')}"


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
