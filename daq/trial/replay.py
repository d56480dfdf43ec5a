"""Replaying a recording: the spec to replay it with, and how far the commands moved.

``daq run --driver replay --from REC.mcap`` starts from the recording's own settings and
changes only what is given on the command line, so a bare replay must reproduce the
recorded commands exactly, and a changed setting shows where the commands part ways.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from daq.core.errors import ConfigError
from daq.recording.reader import load
from daq.trial.spec import TrialSpec

COMMAND_FIELDS = ("u1", "u2", "u1_unsaturated", "u2_unsaturated")
TOLERANCE = 1e-9


def replay_spec(
    recording: Path | str,
    changes: Mapping[str, Any],
    *,
    safety: Mapping[str, float] | None = None,
) -> TrialSpec:
    """The recording's spec, run on the replay driver, with ``changes`` (spec fields) and
    ``safety`` (safety limits by name) applied."""
    frame = load(recording)
    recorded = dict(frame.attrs["trial"].get("spec", {}))
    if not recorded:
        raise ConfigError(f"{recording}: the recording carries no trial spec to replay")
    if frame.empty:
        raise ConfigError(f"{recording}: the recording holds no samples to replay")
    if recorded.get("rate_hz"):
        # As far as the recording went, which is short of the plan if it ended early.
        recorded["duration_s"] = recorded_duration_s(frame, recorded["rate_hz"])
    recorded.update(driver="replay", driver_options={"recording": str(recording)}, realtime=False)
    recorded.update(changes)
    if safety:
        recorded["safety"] = dict(recorded.get("safety", {})) | dict(safety)
    return TrialSpec.from_mapping(recorded, where=str(recording))


def recorded_duration_s(frame: pd.DataFrame, rate_hz: float) -> float:
    """How much trial time a recording's samples cover."""
    return (int(frame["tick"].iloc[-1]) + 1) / float(rate_hz)


def replay_warnings(recording: Path | str, duration_s: float) -> list[str]:
    """What a replay of ``recording`` for ``duration_s`` should be told up front: that the
    recording was cut short, or that it ends before the replay would."""
    frame = load(recording)
    found = []
    if frame.attrs.get("outcome") is None:
        found.append(
            f"{recording} was cut short (it has no recorded outcome): the replay covers only "
            f"its {len(frame)} samples"
        )
    rate = frame.attrs["trial"].get("spec", {}).get("rate_hz")
    if rate and not frame.empty:
        covered = recorded_duration_s(frame, rate)
        if duration_s > covered + 0.5 / float(rate):
            found.append(
                f"{recording} holds {covered:g} s of samples, shorter than the {duration_s:g} s "
                "asked for: past its end the replay holds the last sample, and the safety "
                "checks stop it as a silent sensor"
            )
    return found


@dataclass(frozen=True)
class CommandDiff:
    ticks_recorded: int
    ticks_compared: int
    max_abs: dict[str, float]
    """Largest |replayed − recorded| per command field."""
    first_tick: int | None
    """The first tick where any field differs by more than the tolerance."""
    first_time_s: float | None
    first_field: str | None
    note: str = ""

    @property
    def identical(self) -> bool:
        """Every recorded tick replayed, and none differs."""
        return self.first_tick is None and 0 < self.ticks_compared == self.ticks_recorded

    def describe(self) -> str:
        if self.note:
            return self.note
        if self.ticks_compared == 0:
            return f"no tick of the recording's {self.ticks_recorded} was replayed"
        worst = max(self.max_abs.values())
        if self.first_tick is None and not self.identical:
            return (
                f"matches for the {self.ticks_compared} ticks replayed, but the recording "
                f"has {self.ticks_recorded}"
            )
        if self.identical:
            return f"identical to the recording: {self.ticks_compared} ticks, max |du| {worst:.0e}"
        return (
            f"diverges from tick {self.first_tick} (t = {self.first_time_s:.2f} s) in "
            f"{self.first_field}; max |du| {worst:.4g} over {self.ticks_compared} ticks"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "identical": self.identical,
            "ticks_recorded": self.ticks_recorded,
            "ticks_compared": self.ticks_compared,
            "max_abs": self.max_abs,
            "first_tick": self.first_tick,
            "first_time_s": self.first_time_s,
            "first_field": self.first_field,
            "summary": self.describe(),
        }


def compare_commands(recorded: pd.DataFrame, replayed: pd.DataFrame) -> CommandDiff:
    """Replayed commands against recorded ones, tick by tick."""
    if recorded["u1"].isna().all():
        return CommandDiff(
            len(recorded),
            0,
            {},
            None,
            None,
            None,
            note="the recording holds no commands to compare (imported log)",
        )
    joined = recorded.merge(replayed, on="tick", suffixes=("_recorded", "_replayed"))
    max_abs: dict[str, float] = {}
    first: tuple[int, float, str] | None = None
    for name in COMMAND_FIELDS:
        delta = np.abs(
            joined[f"{name}_replayed"].to_numpy() - joined[f"{name}_recorded"].to_numpy()
        )
        max_abs[name] = float(np.max(delta)) if len(delta) else math.nan
        bad = np.nonzero(delta > TOLERANCE)[0]
        if len(bad):
            row = int(bad[0])
            tick = int(joined["tick"].iloc[row])
            if first is None or tick < first[0]:
                first = (tick, float(joined["time_s_recorded"].iloc[row]), name)
    if first is None:
        return CommandDiff(len(recorded), len(joined), max_abs, None, None, None)
    return CommandDiff(len(recorded), len(joined), max_abs, first[0], first[1], first[2])
