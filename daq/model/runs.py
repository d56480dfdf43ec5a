"""Open-loop runs read from the lab's babble CSV pairs or our own MCAP recordings: commands
held from their times (``time_s,u1,u2``) and the bend the host logged
(``time_s,yaw_deg,pitch_deg``), with stalled sensor segments marked (:func:`valid_samples`)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from daq.core.csvfile import read_numeric_csv
from daq.core.errors import ConfigError, InputFileError

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]

STALL_S = 1.0
"""Both outputs bit-identical for longer than this: the sensor has stalled."""
STALL_RAMP_S = 0.7
"""Also dropped before a stall: the ramp to the fault value and its settling (FACTS)."""


@dataclass
class Run:
    """One open-loop log."""

    name: str
    command_times: Array
    commands: Array
    """(N, 2) pair commands u1, u2, each held until the next."""
    output_times: Array
    outputs: Array
    """(M, 2) logged yaw, pitch in degrees."""
    valid: Mask = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """Samples used: not stalled."""
    source: str = ""
    lab_babble: bool = False
    """One of the lab's babble logs (a CSV pair): simulated with the babble runs' own
    heating and cooling (``actuators.thermal_time_scale`` not applied)."""

    def __post_init__(self) -> None:
        if self.valid.size == 0:
            self.valid = valid_samples(self.output_times, self.outputs)

    @property
    def samples(self) -> int:
        return int(self.valid.sum())

    def scaled(self, time_scale: float) -> Run:
        """The same run with the command times stretched by ``time_scale``."""
        return replace(self, command_times=self.command_times * time_scale)


def valid_samples(times: Array, outputs: Array) -> Mask:
    """False for stalled samples (both outputs unchanged for > STALL_S) and the ramp before."""
    ok = np.ones(len(times), dtype=bool)
    same = np.all(outputs[1:] == outputs[:-1], axis=1)
    start = 0
    for k in range(1, len(times) + 1):
        if k == len(times) or not same[k - 1]:
            if times[k - 1] - times[start] > STALL_S:
                ok[start:k] = False
                ok[(times >= times[start] - STALL_RAMP_S) & (times < times[start])] = False
            start = k
    return ok


# -- loading ------------------------------------------------------------------------------
def load_csv_pair(inputs: Path | str, outputs: Path | str) -> Run:
    """A run from the lab's files: commands ``time_s,u1,u2``, outputs ``time_s,yaw,pitch``."""
    u = read_numeric_csv(inputs, ("time_s", "u1", "u2"))
    y = read_numeric_csv(outputs, ("time_s", "yaw_deg", "pitch_deg"))
    if np.any(np.abs(u[:, 1:]) > 1.0 + 1e-9):
        raise InputFileError(inputs, "commands u1, u2 must be PWM duties within [-1, 1]")
    if y[0, 0] >= u[-1, 0]:
        raise InputFileError(
            outputs,
            f"starts at {y[0, 0]:g} s, after the last command of {inputs} ({u[-1, 0]:g} s): "
            "not a matching input/output pair",
        )
    if np.max(np.abs(y[:, 1:])) > 360.0:
        raise InputFileError(outputs, "holds bends beyond 360 deg: is this an output log?")
    run = Run(
        Path(outputs).stem, u[:, 0], u[:, 1:], y[:, 0], y[:, 1:], source=f"{inputs}",
        lab_babble=True,
    )  # fmt: skip
    if run.samples < 5:
        raise InputFileError(outputs, "has fewer than 5 samples that are not stalled")
    return run


def load_recording(path: Path | str) -> Run:
    """A run from one of our MCAP recordings: applied commands in, new sensor samples out."""
    from daq.recording.reader import load

    frame = load(path)
    if len(frame) < 10:
        raise InputFileError(path, "holds fewer than 10 ticks: too short to fit or check")
    if frame["u1"].isna().any() or frame["u2"].isna().any():
        raise InputFileError(
            path, "holds no commands (an imported log): nothing to fit the limb to"
        )
    controller = frame.attrs["trial"].get("spec", {}).get("controller")
    if controller != "open-loop":
        # In closed loop the commands depend on the output: fitting to them biases the model.
        raise InputFileError(path, f"is a closed-loop trial ({controller}); fit on open-loop runs")
    t = frame["time_s"].to_numpy(dtype=float)
    u = frame[["u1", "u2"]].to_numpy(dtype=float)
    fresh = np.concatenate([[True], np.diff(frame["sensor_sequence"].to_numpy()) != 0])
    y = frame[["yaw_deg", "pitch_deg"]].to_numpy(dtype=float)[fresh]
    return Run(Path(path).stem, t, u, t[fresh], y, source=str(path))


_NUMBER = re.compile(r"(\d+)$")


def pair_files(paths: Sequence[Path]) -> list[Run]:
    """Runs from files and folders: ``.mcap`` recordings, and CSVs paired by the number their
    name ends in, an output log being the one with ``output`` in its name."""
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            files += sorted(p for p in path.iterdir() if p.suffix in (".csv", ".mcap"))
        elif not path.exists():
            raise InputFileError(path, "no such file")
        else:
            files.append(path)
    runs: list[Run] = []
    inputs: dict[str, Path] = {}
    outputs: dict[str, Path] = {}
    for file in files:
        if file.suffix == ".mcap":
            runs.append(load_recording(file))
            continue
        if file.suffix != ".csv":
            raise InputFileError(file, "is neither a CSV log nor an MCAP recording")
        match = _NUMBER.search(file.stem)
        if match is None:
            raise InputFileError(
                file, "cannot be paired: its name must end in the run's number (pwm_babble3.csv)"
            )
        side = outputs if "output" in file.stem.lower() else inputs
        if match.group(1) in side:
            raise InputFileError(file, f"is a second log for run {match.group(1)}")
        side[match.group(1)] = file
    for number in sorted(set(inputs) | set(outputs), key=int):
        if number not in outputs:
            raise InputFileError(inputs[number], f"has no output log for run {number}")
        if number not in inputs:
            raise InputFileError(outputs[number], f"has no input log for run {number}")
        runs.append(load_csv_pair(inputs[number], outputs[number]))
    if not runs:
        raise ConfigError("no runs given: pass input/output CSV pairs, folders or .mcap files")
    return runs
