"""The live view on the wall clock, drawn in the loop's idle time: how often it draws, and a
failed redraw costing only the view."""

from __future__ import annotations

import logging
import time
from io import StringIO
from pathlib import Path

import pytest
from rich.console import Console

import daq
from daq.cli.console import ProgressDisplay
from daq.trial.spec import TrialSpec, run_trial

REALTIME = TrialSpec(duration_s=2.0, realtime=True)


def test_the_panel_is_redrawn_at_most_ten_times_a_second(tmp_path: Path) -> None:
    out = StringIO()
    view = ProgressDisplay(Console(file=out, force_terminal=True, width=100))
    start = time.monotonic()
    result = run_trial(REALTIME, tmp_path / "t.mcap", subscribers=[view])
    wall_s = time.monotonic() - start
    assert result.ok
    assert 1 <= view.redraws <= 10 * wall_s + 1, (view.redraws, wall_s)
    assert "s left" in out.getvalue()  # what was drawn is the panel


def test_off_a_terminal_a_line_every_few_seconds(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    view = ProgressDisplay(Console(file=StringIO(), force_terminal=False), line_every_s=0.5)
    with caplog.at_level(logging.INFO, logger="daq.cli.console"):
        start = time.monotonic()
        assert run_trial(REALTIME, tmp_path / "t.mcap", subscribers=[view]).ok
        wall_s = time.monotonic() - start
    progress = [r.getMessage() for r in caplog.records if "/2 s: error yaw" in r.getMessage()]
    assert 1 <= len(progress) <= wall_s / 0.5 + 1, (progress, wall_s)


class BrokenTerminal(StringIO):
    """A terminal that goes away when the first panel with a tick in it is drawn (between
    ticks: ``start`` draws the panel before any tick, and so does the run that measures the
    redraw)."""

    def write(self, text: str) -> int:
        if "s left" in text:
            raise OSError(5, "Input/output error")
        return super().write(text)


def test_a_redraw_that_fails_costs_only_the_view(tmp_path: Path) -> None:
    terminal = BrokenTerminal()
    view = ProgressDisplay(Console(file=terminal, force_terminal=True, width=100))
    path = tmp_path / "t.mcap"
    result = run_trial(REALTIME, path, subscribers=[view])
    assert result.ok, result.reason
    frame = daq.load(path)
    # Every tick is there, or was skipped and counted (a loaded machine may skip one).
    assert frame.attrs["complete"] and len(frame) + result.outcome.overruns == 200
    (failure,) = [e for e in frame.attrs["events"] if e["kind"] == "view"]
    assert failure["message"].startswith("the live view failed in idle: OSError")
    assert "Input/output error" in failure["message"]
