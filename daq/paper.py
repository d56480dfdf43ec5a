"""The paper's published numbers, and our values beside them.

These are the values *printed* in Patterson et al. (2022): Table 1 (trajectory tracking,
mean absolute error) and the step errors quoted in Section V. Recomputed from the lab's
raw logs they agree to the last digit except two roundings (5.19 for the first K_P = 2
yaw value, printed 5.18; 2.20 for the K_P = 2 step's yaw, printed 2.19).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pandas as pd


@dataclass(frozen=True)
class PaperValue:
    kind: str
    """``trajectory`` or ``step``."""
    kp: float
    duration_s: float | None
    """The trajectory's duration; None for steps."""
    yaw_deg: float
    pitch_deg: float


PAPER_TABLE1: tuple[PaperValue, ...] = (
    PaperValue("trajectory", 0.5, 120.0, 8.44, 4.84),
    PaperValue("trajectory", 0.5, 60.0, 9.37, 5.52),
    PaperValue("trajectory", 2.0, 120.0, 5.18, 2.93),
    PaperValue("trajectory", 2.0, 60.0, 6.43, 3.84),
    PaperValue("trajectory", 2.0, 30.0, 7.35, 4.69),
    PaperValue("trajectory", 2.0, 15.0, 12.02, 6.68),
)
PAPER_STEPS: tuple[PaperValue, ...] = (
    PaperValue("step", 2.0, None, 2.19, 1.94),
    PaperValue("step", 0.5, None, 4.65, 3.74),
)
PAPER_KI = 1.5
"""Every published run used K_I = 1.5."""


def paper_value(
    kind: str, kp: float | None, ki: float | None, duration_s: float | None
) -> PaperValue | None:
    """The published number for a run like this one, if the paper has one."""
    if kp is None or ki is None or not math.isclose(ki, PAPER_KI):
        return None
    for value in (*PAPER_TABLE1, *PAPER_STEPS):
        if value.kind != kind or not math.isclose(value.kp, kp):
            continue
        if kind == "step" or (
            duration_s is not None and math.isclose(value.duration_s or 0.0, duration_s)
        ):
            return value
    return None


def comparison(report: pd.DataFrame) -> pd.DataFrame:
    """Our value, the paper's and the difference, in Table 1's order and then the steps.

    ``report`` is the frame :func:`daq.report.report_frame` returns. Recordings the paper
    has no number for are listed last, with an empty paper column.
    """
    rows = []
    order = {v: i for i, v in enumerate((*PAPER_TABLE1, *PAPER_STEPS))}
    for record in report.to_dict(orient="records"):
        published = paper_value(record["metric"], record["kp"], record["ki"], record["period_s"])
        row = {
            "table": "Table 1" if record["metric"] == "trajectory" else "steps",
            "kp": record["kp"],
            "duration_s": record["period_s"] if record["metric"] == "trajectory" else None,
            "recording": record["recording"],
            "source": record["source"],
            "_order": order.get(published, len(order)) if published else len(order),
        }
        for axis in ("yaw", "pitch"):
            ours = record[f"{axis}_error_deg"]
            theirs = getattr(published, f"{axis}_deg") if published else math.nan
            row[f"{axis}_ours_deg"] = ours
            row[f"{axis}_paper_deg"] = theirs
            row[f"{axis}_diff_deg"] = ours - theirs
        rows.append(row)
    frame = pd.DataFrame(rows)
    if frame.empty:
        return frame
    return (
        frame.sort_values(["_order", "recording"], kind="stable")
        .drop(columns="_order")
        .reset_index(drop=True)
    )
