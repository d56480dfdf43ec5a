"""A trial kept in memory: the one subscriber that holds everything the loop publishes.

A sweep's worker scores its trial from it instead of reading the recording back
(:meth:`MemoryRecording.frame` is the frame :func:`daq.load` gives: the columns the metrics
read, the same ``attrs``), the closed-loop calibration reads its angles, and tests look at
what a trial published (``daq.testing`` re-exports it as ``CollectingSubscriber``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from daq.core.samples import Outcome, TickSample

if TYPE_CHECKING:
    import pandas as pd

FRAME_COLUMNS = (
    ("tick", "u4"),
    ("time_s", "f8"),
    ("reference_yaw_deg", "f8"),
    ("reference_pitch_deg", "f8"),
    ("yaw_deg", "f8"),
    ("pitch_deg", "f8"),
    ("u1", "f8"),
    ("u2", "f8"),
    ("saturated", "?"),
)
"""The columns of :meth:`MemoryRecording.frame` and their types, as the recording has them."""


@dataclass
class MemoryRecording:
    """Every start, sample, event and outcome of the trials it listens to, as published."""

    info: dict[str, Any] | None = None
    samples: list[TickSample] = field(default_factory=list)
    events: list[tuple[float, str, str]] = field(default_factory=list)
    outcomes: list[Outcome] = field(default_factory=list)

    def start(self, info: dict[str, Any]) -> None:
        self.info = info

    def sample(self, sample: TickSample) -> None:
        self.samples.append(sample)

    def event(self, time_s: float, kind: str, message: str) -> None:
        self.events.append((time_s, kind, message))

    def stop(self, outcome: Outcome) -> None:
        self.outcomes.append(outcome)

    @property
    def times(self) -> list[float]:
        """Each tick's trial time."""
        return [sample.time_s for sample in self.samples]

    @property
    def angles(self) -> list[tuple[float, float]]:
        """Each tick's measured (yaw, pitch), degrees."""
        return [(sample.yaw_deg, sample.pitch_deg) for sample in self.samples]

    def frame(self) -> pd.DataFrame:
        """What :func:`daq.analysis.metrics.summary` reads, as :func:`daq.load` gives it: a
        row per tick, the trial's configuration and outcome in ``attrs`` (a test holds the
        two equal)."""
        import numpy as np
        import pandas as pd

        names = [name for name, _ in FRAME_COLUMNS]
        # One float array of every value, then a column each in its own type: exact, as
        # ticks (< 2**32) and flags are whole numbers a float holds, and 3x faster than
        # building each column from Python values.
        rows = [tuple(getattr(sample, name) for name in names) for sample in self.samples]
        table = np.array(rows, dtype=np.float64).reshape(len(rows), len(names))
        frame = pd.DataFrame(
            {
                name: table[:, column].astype(dtype)
                for column, (name, dtype) in enumerate(FRAME_COLUMNS)
            }
        )
        trial = json.loads(json.dumps(self.info or {}))  # as the recording holds it
        outcome = asdict(self.outcomes[-1]) if self.outcomes else None
        frame.attrs.update(trial=trial, outcome=outcome)
        return frame
