"""Golden recordings: short simulated trials kept in the repository, with their report values.

``check`` catches any drift in the controllers, the loop or the simulator, in two ways:

1. *replay* each recording with its own settings: the controller must produce the recorded
   commands exactly (to 1e-9), tick by tick — this pins the controllers down;
2. *re-run* each recording's spec on the simulated limb: the report values must match the
   ones checked in beside the recordings — this pins the whole closed loop down.

``update`` regenerates both when a change is intended (see data/README.md).
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controllers import CONTROLLERS
from daq.analysis.metrics import summary
from daq.core.errors import InputFileError, InterruptedByUserError
from daq.recording.reader import load
from daq.trial.replay import compare_commands, replay_spec
from daq.trial.spec import TrialResult, TrialSpec, run_trial

EXPECTED_FILE = "expected.json"
CHECKED_FIELDS = (
    "samples",
    "yaw_error_deg",
    "pitch_error_deg",
    "saturation_share",
    "overruns",
    "exit_status",
)
METRIC_TOLERANCE = 1e-6
"""Re-run metrics may differ in the last bits across platforms; anything real is far larger."""


def golden_specs() -> dict[str, TrialSpec]:
    """Each controller on a step and on a trajectory, 10 s each."""
    specs: dict[str, TrialSpec] = {}
    for controller in CONTROLLERS:
        specs[f"{controller}_step"] = TrialSpec(
            controller=controller,
            reference="step",
            step_on_s=1.0,
            step_off_s=8.0,
            duration_s=10.0,
            seed=1,
        )
        specs[f"{controller}_figure8"] = TrialSpec(
            controller=controller, reference="figure8", period_s=10.0, duration_s=10.0, seed=2
        )
    return specs


def update(folder: Path) -> dict[str, dict[str, Any]]:
    """Record every golden trial into ``folder`` and write the expected report values."""
    folder.mkdir(parents=True, exist_ok=True)
    expected: dict[str, dict[str, Any]] = {}
    for name, spec in golden_specs().items():
        path = folder / f"{name}.mcap"
        path.unlink(missing_ok=True)
        _completed(run_trial(spec, path))
        row = summary(load(path))
        expected[name] = {field: row[field] for field in CHECKED_FIELDS}
    (folder / EXPECTED_FILE).write_text(json.dumps(expected, indent=2, sort_keys=True) + "\n")
    return expected


@dataclass(frozen=True)
class Finding:
    recording: str
    field: str
    detail: str

    def __str__(self) -> str:
        return f"{self.recording}: {self.field}: {self.detail}"


def _expected(folder: Path) -> dict[str, dict[str, Any]]:
    path = folder / EXPECTED_FILE
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputFileError(
            path, "no expected values; run `daq golden update` to make them"
        ) from None
    except json.JSONDecodeError as exc:
        raise InputFileError(path, f"is not valid JSON: {exc.msg}", line=exc.lineno) from None
    if not isinstance(data, dict) or not data:
        raise InputFileError(path, "must map recording names to their expected report values")
    return data


def check(folder: Path, *, kp_scale: float = 1.0) -> list[Finding]:
    """Every difference from the golden recordings (none means the check passed).

    ``kp_scale`` multiplies every K_P, to show what the check reports for a changed gain.
    """
    findings: list[Finding] = []
    with tempfile.TemporaryDirectory() as scratch:
        for name, expected in sorted(_expected(folder).items()):
            recording = folder / f"{name}.mcap"
            recorded = load(recording)
            spec = TrialSpec.from_mapping(recorded.attrs["trial"]["spec"], where=str(recording))
            changes: dict[str, Any] = {"kp": spec.kp * kp_scale} if kp_scale != 1.0 else {}

            replayed_path = Path(scratch) / f"{name}.replay.mcap"
            _completed(run_trial(replay_spec(recording, changes), replayed_path))
            diff = compare_commands(recorded, load(replayed_path))
            if not diff.identical:
                findings.append(Finding(name, diff.first_field or "commands", diff.describe()))

            rerun_path = Path(scratch) / f"{name}.rerun.mcap"
            _completed(run_trial(spec.with_changes(**changes), rerun_path))
            row = summary(load(rerun_path))
            for field in CHECKED_FIELDS:
                if not _same(row[field], expected[field]):
                    findings.append(
                        Finding(name, field, f"expected {expected[field]!r}, got {row[field]!r}")
                    )
    return findings


def _same(actual: Any, expected: Any) -> bool:
    if isinstance(expected, float) or isinstance(actual, float):
        if expected is None or actual is None:
            return expected is actual
        if math.isnan(float(expected)) and math.isnan(float(actual)):
            return True
        return math.isclose(
            float(actual), float(expected), rel_tol=METRIC_TOLERANCE, abs_tol=METRIC_TOLERANCE
        )
    return bool(actual == expected)


def _completed(result: TrialResult) -> TrialResult:
    """A golden trial that a signal stopped stops the whole check."""
    if result.interrupted is not None:
        raise InterruptedByUserError(result.interrupted, f"interrupted by {result.interrupted}")
    return result
