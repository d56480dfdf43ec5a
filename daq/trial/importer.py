"""Importing the lab's CSV logs (``host_time_s,yaw_deg,pitch_deg``) as daq recordings.

An imported recording has the same topics and metadata fields as one made by ``daq run``,
with ``source: "daq import"`` and an ``import`` entry saying where it came from, so every
command (report, replay) treats both alike. What the logs do not hold is left unknown, not
invented: the commands the limb's firmware computed are NaN, and lateness is NaN.

The reference in force at a log time t is the last command with command time strictly
less than t (zero before the first), the rule the paper's Table 1 was computed with.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import itertools
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.analysis.rejection import find_left_out, left_out_seconds
from daq.core.csvfile import read_numeric_csv
from daq.core.environment import git_revision, versions
from daq.core.errors import ConfigError, InputFileError
from daq.core.files import check_folders_above, written_whole
from daq.core.loop import OVERRUN_POLICY
from daq.core.references import COMMAND_LIMITS, Step
from daq.core.safety import SafetyLimits
from daq.core.samples import Outcome, TickSample
from daq.recording.writer import McapRecorder
from daq.trial.spec import TrialSpec

LOG_COLUMNS = ("host_time_s", "yaw_deg", "pitch_deg")
COMMAND_COLUMNS = ("time_s", "yaw_deg", "pitch_deg")
LOG_LIMITS = dict.fromkeys(LOG_COLUMNS[1:], SafetyLimits().sensor_range_deg)
"""A logged bend beyond the sensor's range is not a measurement: the row is refused."""

SPEEDS_S = {"slow": 120.0, "fast": 60.0, "vfast": 30.0, "vvfast": 15.0}
"""The lab's names for the trajectory durations."""

_GAIN_TOKEN = r"(?P<kp>\d+)_(?P<ki_whole>\d+)-(?P<ki_frac>\d+)"
_SPEED_TOKEN = r"(?P<speed>slow|fast|vfast|vvfast)"
_LAB_NAMES = (
    # trajectory-test-output-2_1-5_fast_08-10-2021_13-56-05.csv
    re.compile(rf"trajectory-test-output-{_GAIN_TOKEN}_{_SPEED_TOKEN}(?:[_-].*)?\.csv", re.I),
    # step_05_1-5.csv
    re.compile(rf"step_{_GAIN_TOKEN}(?:[_-].*)?\.csv", re.I),
)
"""The lab's two naming schemes, with the gain token at its place: only there does it count
(a date elsewhere in a name, ``30-09-2021_12-24-55``, is not a gain)."""

IMPORT_GAIN_LIMIT = 100.0
"""Gains beyond this are not the lab's (they ran K_P 0.5 and 2, K_I 1.5): refused."""


@dataclass(frozen=True)
class LabRun:
    """What the lab's file names say: ``..._2_1-5_fast_...`` is K_P 2, K_I 1.5, 60 s."""

    kp: float | None = None
    ki: float | None = None
    period_s: float | None = None


def parse_lab_name(name: str) -> LabRun:
    """Gains and duration from a lab log's file name, if it follows the lab's scheme."""
    stem = Path(name).name
    for pattern in _LAB_NAMES:
        match = pattern.fullmatch(stem)
        if match is None:
            continue
        whole = match.group("kp")
        # "05" is 0.5 and "2" is 2: a leading zero marks a decimal point after it.
        kp = float(f"0.{whole[1:]}") if whole.startswith("0") and len(whole) > 1 else float(whole)
        ki = float(f"{match.group('ki_whole')}.{match.group('ki_frac')}")
        speed = match.groupdict().get("speed")
        return LabRun(kp, ki, SPEEDS_S[speed.lower()] if speed else None)
    return LabRun()


def held_reference(
    log_t: NDArray[np.float64], commands: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The command in force at each log time: the last one strictly before it, else zero."""
    index = np.searchsorted(commands[:, 0], log_t, side="left") - 1
    reference = np.zeros((len(log_t), 2))
    known = index >= 0
    reference[known] = commands[index[known], 1:]
    return reference


def step_reference(log_t: NDArray[np.float64], step: Step) -> NDArray[np.float64]:
    return np.array([step(t) for t in log_t]).reshape(len(log_t), 2)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass(frozen=True)
class ImportRequest:
    log: Path
    commands: Path | None = None
    step: Step | None = None
    kp: float | None = None
    ki: float | None = None
    period_s: float | None = None
    controller: str = "svd-hanus"
    setpoints: tuple[tuple[float, float, float], ...] | None = None
    """(time_s, yaw_deg, pitch_deg) from the log's first row, each in force until the next;
    NaN where the lab's reference is not known."""

    @property
    def unix_time(self) -> bool:
        """A log stamped in Unix time (the disturbance logs), whose gains no name carries."""
        first = read_numeric_csv(self.log, LOG_COLUMNS, limits=LOG_LIMITS)[0, 0]
        return bool(first > 1e9)

    def resolved(self) -> ImportRequest:
        """Gains and period from the options, else from the file name; errors if unknown."""
        for given in (self.log, self.commands):
            if given is not None and not given.is_file():
                problem = "is a folder, not a CSV file" if given.is_dir() else "no such file"
                raise InputFileError(given, problem)
        references = [self.commands, self.step, self.setpoints]
        if sum(reference is not None for reference in references) != 1:
            raise ConfigError(
                "give the reference as a command file, as step timing or as setpoints (exactly one)"
            )
        named = parse_lab_name(self.log.name)
        kp = self.kp if self.kp is not None else named.kp
        ki = self.ki if self.ki is not None else named.ki
        # A held log (setpoints, or commands under Unix time) names no gains: left unknown.
        gains_optional = self.setpoints is not None or (
            self.commands is not None and self.unix_time
        )
        if (kp is None or ki is None) and not gains_optional:
            raise ConfigError(
                f"{self.log.name}: the gains are not in the file name (the lab's names carry "
                "them as 2_1-5 or 05_1-5 after 'trajectory-test-output-' or 'step_'); "
                "pass --kp and --ki"
            )
        period = self.period_s if self.period_s is not None else named.period_s
        for label, value in (("--kp", kp), ("--ki", ki)):
            if value is None:
                continue
            if not math.isfinite(value) or not 0 <= value <= IMPORT_GAIN_LIMIT:
                raise ConfigError(
                    f"{label} {value:g} is not a plausible gain (0 to {IMPORT_GAIN_LIMIT:g})"
                )
        if period is not None and (not math.isfinite(period) or period <= 0):
            raise ConfigError(f"--period must be a positive number of seconds, got {period:g}")
        if self.setpoints is not None:
            times = [row[0] for row in self.setpoints]
            if not times or any(b <= a for a, b in itertools.pairwise(times)):
                raise ConfigError(f"--setpoints: the times must increase, got {times}")
        return ImportRequest(
            self.log, self.commands, self.step, kp, ki, period, self.controller, self.setpoints
        )


def _reference_of(
    request: ImportRequest, t: NDArray[np.float64]
) -> tuple[NDArray[np.float64], dict[str, Any], str]:
    """The reference at each log time, its description and its name in the spec."""
    reference_info: dict[str, Any]
    if request.commands is not None:
        commands = read_numeric_csv(request.commands, COMMAND_COLUMNS, limits=COMMAND_LIMITS)
        reference = held_reference(t, commands)
        reference_info = {
            "kind": "csv",
            "source": request.commands.name,
            "rows": len(commands),
            "end_s": float(commands[-1, 0]),
            "period_s": request.period_s,
            "rule": "last command strictly before each log time; zero before the first",
        }
        reference_name = request.commands.name
    elif request.setpoints is not None:
        rows = np.array(request.setpoints, dtype=float).reshape(-1, 3)
        reference = held_reference(t, rows)
        reference_info = {
            "kind": "setpoints",
            "setpoints": [[None if math.isnan(v) else v for v in row] for row in rows.tolist()],
            "rule": "last setpoint strictly before each log time; zero before the first; "
            "NaN (null) where the lab's reference is not known",
        }
        reference_name = "setpoints"
    else:
        step = request.step
        assert step is not None
        reference = step_reference(t, step)
        reference_info = step.describe()
        reference_name = "step"
    return reference, reference_info, reference_name


def import_log(request: ImportRequest, out: Path, *, overwrite: bool = False) -> Path:
    """Write the recording for one lab log. Nothing is written unless the inputs are valid."""
    request = request.resolved()
    check_folders_above(out)
    if out.exists() and not overwrite:
        raise ConfigError(f"{out} exists; choose another --out or pass --overwrite")
    log = read_numeric_csv(request.log, LOG_COLUMNS, limits=LOG_LIMITS)
    t = log[:, 0] - log[0, 0]
    reference, reference_info, reference_name = _reference_of(request, t)
    # The disturbance logs' format (Unix time, or held setpoints): their gaps and freezes
    # are left out. The paper's logs are scored as the paper scored them.
    held = request.setpoints is not None or log[0, 0] > 1e9
    left_out = find_left_out(t, log[:, 1:]) if held else []
    epoch_start = float(log[0, 0]) if log[0, 0] > 1e9 else None
    info = _trial_info(request, log, t, reference_info, reference_name, epoch_start)
    if left_out:  # only then: imports of clean logs stay as they were
        info["import"]["left_out"] = [span.describe() for span in left_out]
        info["import"]["left_out_s"] = left_out_seconds(left_out, 0.0, float(t[-1]))
    events = [
        (span.from_s, span.kind, f"{span.kind}: {span.from_s:.2f}-{span.to_s:.2f} s left out")
        for span in left_out
    ]
    _write_atomically(out, info, _samples(log, t, reference), epoch_start, events)
    return out


def _trial_info(
    request: ImportRequest,
    log: np.ndarray,
    t: np.ndarray,
    reference_info: dict[str, Any],
    reference_name: str,
    epoch_start: float | None,
) -> dict[str, Any]:
    """The recording's trial metadata for a lab log: what is known of how it ran."""
    period = float(np.median(np.diff(t))) if len(t) > 1 else math.nan
    rate = 1.0 / period if period > 0 else math.nan
    spec = TrialSpec().to_dict() | {
        "controller": request.controller,
        "kp": request.kp,
        "ki": request.ki,
        "reference": reference_name,
        "period_s": request.period_s,
        "duration_s": float(t[-1]),
        "rate_hz": rate,
        "driver": "imported",
        "label": request.log.stem,
    }
    return {
        "spec": spec,
        "engine": "imported",  # neither the loop nor the kernel: the lab's host ran it
        "controller": {
            "name": request.controller,
            "kp": request.kp,
            "ki": request.ki,
            "ran_on": "limb firmware",
        },
        "controller_package": {"name": "the lab's limb firmware", "version": "unknown"},
        "reference": reference_info,
        "driver": {"name": "imported", "note": "the lab's host log; commands were not logged"},
        "safety": {},
        "loop": {
            "rate_hz": rate,
            "duration_s": float(t[-1]),
            "clock": "host log",
            "overrun_policy": OVERRUN_POLICY,
        },
        "versions": versions(),
        "git_revision": git_revision(),
        "created_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "source": "daq import",
        "imported": True,
        "import": {
            "log": request.log.name,
            "log_sha256": _sha256(request.log),
            "commands": request.commands.name if request.commands else None,
            "commands_sha256": _sha256(request.commands) if request.commands else None,
            "rows": len(log),
            "host_start_unix_s": epoch_start,
        },
    }


def _samples(log: np.ndarray, t: np.ndarray, reference: np.ndarray) -> list[TickSample]:
    """A log's rows as samples: the measurement and the reference; no commands were logged."""
    return [
        TickSample(
            tick=i,
            time_s=float(t[i]),
            lateness_s=math.nan,
            reference_yaw_deg=float(reference[i, 0]),
            reference_pitch_deg=float(reference[i, 1]),
            yaw_deg=float(log[i, 1]),
            pitch_deg=float(log[i, 2]),
            sensor_time_s=float(t[i]),
            sensor_sequence=i,
            u1_unsaturated=math.nan,
            u2_unsaturated=math.nan,
            u1=math.nan,
            u2=math.nan,
            saturated=False,
            limit_flags=0,
        )
        for i in range(len(log))
    ]


def _write_atomically(
    out: Path,
    info: dict[str, Any],
    samples: Iterable[TickSample],
    epoch_s: float | None,
    events: Iterable[tuple[float, str, str]] = (),
) -> None:
    """Write to a temporary file beside ``out`` and rename: never a half-written recording."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            f"--out {out}: cannot make the folder {out.parent} ({exc.strerror or exc})"
        ) from None
    try:
        with written_whole(out) as temporary:
            recorder = McapRecorder(
                temporary,
                epoch_ns=None if epoch_s is None else round(epoch_s * 1e9),
                overwrite=True,  # the empty file written_whole made for us
                background=False,  # no deadlines here
            )
            recorder.start(info)
            for time_s, kind, message in events:
                recorder.event(time_s, kind, message)
            last = 0.0
            count = 0
            for sample in samples:
                recorder.sample(sample)
                last = sample.time_s
                count += 1
            recorder.stop(Outcome("success", "imported", count, 0, math.nan, last))
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot write it ({exc.strerror or exc})") from None


# The paper's eight logs and how FACTS says each was run (timing read off the logs).
PAPER_TRAJECTORY_COMMANDS = {
    "slow": "patrick_traj_4.csv",
    "fast": "patrick_traj-8-3.csv",
    "vfast": "patrick_traj_30sec.csv",
    "vvfast": "patrick_traj_15sec.csv",
}
PAPER_STEPS = {
    "step_2_1-5.csv": Step(amplitude_deg=-30.0, on_s=6.18, off_s=16.78, window_start_s=6.4),
    "step_05_1-5.csv": Step(amplitude_deg=-30.0, on_s=6.28, off_s=18.2, window_start_s=6.5),
}


def paper_requests(paper_data: Path) -> list[ImportRequest]:
    """An import request for each of the paper's logs under ``paper_data``."""
    trajectories = paper_data / "trajectories"
    steps = paper_data / "steps"
    if not trajectories.is_dir() or not steps.is_dir():
        raise InputFileError(
            paper_data, "has no trajectories/ and steps/ folders of the paper's logs"
        )
    requests = []
    for log in sorted(trajectories.glob("trajectory-test-output-*.csv")):
        match = _LAB_NAMES[0].fullmatch(log.name)
        if match is None:
            raise InputFileError(
                log, "is not named as the lab's logs are (…-output-2_1-5_fast_….csv)"
            )
        commands = PAPER_TRAJECTORY_COMMANDS[match.group("speed").lower()]
        requests.append(ImportRequest(log, commands=trajectories / commands))
    for name, timing in PAPER_STEPS.items():
        requests.append(ImportRequest(steps / name, step=timing))
    return requests
