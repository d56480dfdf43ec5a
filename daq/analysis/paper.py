"""The paper's published numbers, and our values beside them.

These are the values *printed* in Patterson et al. (2022): Table 1 (trajectory tracking,
mean absolute error) and the step errors quoted in Section V. Recomputed from the lab's
raw logs they agree to the last digit except two roundings (5.19 for the first K_P = 2
yaw value, printed 5.18; 2.20 for the K_P = 2 step's yaw, printed 2.19).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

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


PAPER_CONTROLLER = "svd-hanus"
"""The paper's controller: SVD decoupling with Hanus anti-windup (the lab's logs ran it)."""

PAPER_STEP_DEG = 30.0
"""Both published steps were 30° on both axes (the raw logs step to −30°)."""


def paper_value(run: Mapping[str, Any]) -> PaperValue | None:
    """The published number for a run like this one (a report row), if the paper has one.

    Like means: the paper's controller (svd-hanus) and law (the standard PI form), its K_P
    and K_I, and for a trajectory the paper's trajectory (ours, or an imported log of the
    lab's command files) of the same duration, run to its end; for a step, a 30° step whose
    error was measured and does not exceed the step (a larger one means the limb went the
    other way).
    """
    if run.get("controller") != PAPER_CONTROLLER:
        return None
    kp, ki = run.get("kp"), run.get("ki")
    if kp is None or ki is None or not math.isclose(ki, PAPER_KI):
        return None
    if run.get("pi_form", "standard") != "standard":
        return None
    kind, period = run.get("metric"), run.get("period_s")
    if kind == "trajectory":
        if run.get("reference") not in ("paper", "csv") or period is None:
            return None
        if run.get("duration_s", 0.0) < period:
            return None
    elif kind == "step":
        amplitude = run.get("amplitude_deg")
        if amplitude is None or not math.isclose(abs(amplitude), PAPER_STEP_DEG):
            return None
        errors = [run.get("yaw_error_deg"), run.get("pitch_error_deg")]
        if any(e is None or not math.isfinite(e) or e > abs(amplitude) for e in errors):
            return None  # no hold window in the trial, or a limb that went the other way
    for value in (*PAPER_TABLE1, *PAPER_STEPS):
        if value.kind != kind or not math.isclose(value.kp, kp):
            continue
        if kind == "step" or math.isclose(value.duration_s or 0.0, period or 0.0):
            return value
    return None


def comparison(report: pd.DataFrame) -> pd.DataFrame:
    """Our value, the paper's and the difference, in Table 1's order and then the steps.

    ``report`` is the frame :func:`daq.analysis.report.read_reports` gives. Only recordings
    comparable to one of the paper's runs (see :func:`paper_value`) are listed.
    """
    rows = []
    order = {v: i for i, v in enumerate((*PAPER_TABLE1, *PAPER_STEPS))}
    for record in report.to_dict(orient="records"):
        published = paper_value({str(key): value for key, value in record.items()})
        if published is None:
            continue
        row = {
            "table": "Table 1" if record["metric"] == "trajectory" else "steps",
            "controller": record["controller"],
            "kp": record["kp"],
            "duration_s": record["period_s"] if record["metric"] == "trajectory" else None,
            "recording": record["recording"],
            "source": record["source"],
            "_order": order[published],
        }
        for axis in ("yaw", "pitch"):
            ours = record[f"{axis}_error_deg"]
            theirs = getattr(published, f"{axis}_deg")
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
