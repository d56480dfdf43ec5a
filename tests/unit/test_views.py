"""A view that fails costs only that view: the trial goes on, its recording is complete and
says which view failed and how. The recorder's failure still ends the trial."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import pytest

import daq
from daq.core.clock import VirtualClock
from daq.core.errors import RecordingError
from daq.core.samples import Outcome, TickSample
from daq.core.views import VIEW_EVENT, View, ViewGroup, with_views
from daq.recording.writer import McapRecorder
from daq.testing import CollectingSubscriber, ScriptedDriver
from daq.trial.spec import TrialSpec, run_trial

SPEC = TrialSpec(duration_s=1.0, reference="step", step_on_s=0.0)
TICKS = 100
FAIL_AT_TICK = 40


class BrokenView(View):
    """Raises in ``where`` (at tick 40 for ``sample``, at the first ``event`` for ``event``)
    and counts every call it gets, before and after."""

    name: ClassVar[str] = "broken view"

    def __init__(self, where: str, error: Exception | None = None) -> None:
        self.where = where
        self.error = error or ValueError("the terminal went away")
        self.calls: dict[str, int] = {"start": 0, "sample": 0, "event": 0, "stop": 0}
        self.closed = 0

    def _maybe_fail(self, method: str) -> None:
        self.calls[method] += 1
        if method == self.where:
            raise self.error

    def start(self, info: dict[str, Any]) -> None:
        self._maybe_fail("start")

    def sample(self, sample: TickSample) -> None:
        if sample.tick == FAIL_AT_TICK:
            self._maybe_fail("sample")
        else:
            self.calls["sample"] += 1

    def event(self, time_s: float, kind: str, message: str) -> None:
        self._maybe_fail("event")

    def stop(self, outcome: Outcome) -> None:
        self._maybe_fail("stop")

    def close(self) -> None:
        self.closed += 1


class WatchingView(CollectingSubscriber, View):
    """A view that works: keeps everything, to show the others are not disturbed."""

    name: ClassVar[str] = "watching view"


def view_events(path: Path) -> list[dict[str, Any]]:
    return [e for e in daq.load(path).attrs["events"] if e["kind"] == VIEW_EVENT]


@pytest.mark.parametrize("where", ["start", "sample", "event", "stop"])
def test_a_view_that_raises_is_recorded_and_dropped_and_the_trial_goes_on(
    tmp_path: Path, where: str
) -> None:
    broken, watching = BrokenView(where), WatchingView()
    path = tmp_path / "t.mcap"
    result = run_trial(SPEC, path, subscribers=[broken, watching])

    assert result.ok, result.reason
    frame = daq.load(path)
    assert frame.attrs["complete"] and frame.attrs["outcome"]["exit_status"] == "success"
    assert len(frame) == TICKS and list(frame["tick"]) == list(range(TICKS))
    (failure,) = view_events(path)
    assert "broken view" in failure["message"] and where in failure["message"]
    assert "ValueError: the terminal went away" in failure["message"]
    assert failure["level"] == "WARNING"
    # The other view saw the whole trial, and heard of the failure unless it came at the end.
    assert len(watching.samples) == TICKS and len(watching.outcomes) == 1
    heard = [message for _, kind, message in watching.events if kind == VIEW_EVENT]
    assert heard == ([] if where == "stop" else [failure["message"]])


@pytest.mark.parametrize("where", ["start", "sample", "event"])
def test_a_failed_view_gets_nothing_more_and_is_closed(tmp_path: Path, where: str) -> None:
    broken = BrokenView(where)
    run_trial(SPEC, tmp_path / "t.mcap", subscribers=[broken])
    # Up to the call that failed, and none after it.
    assert broken.calls[where] == (FAIL_AT_TICK + 1 if where == "sample" else 1)
    assert broken.calls["stop"] == 0 and broken.closed == 1


def test_a_view_failing_mid_trial_is_recorded_at_the_tick_it_failed(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    run_trial(SPEC, path, subscribers=[BrokenView("sample")])
    (failure,) = view_events(path)
    assert failure["time_s"] == pytest.approx(FAIL_AT_TICK / SPEC.rate_hz, abs=1e-9)


def test_ctrl_c_in_a_view_still_interrupts_the_trial(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    result = run_trial(SPEC, path, subscribers=[BrokenView("sample", KeyboardInterrupt())])  # type: ignore[arg-type]
    assert result.interrupted == "Ctrl-C" and not result.ok
    assert result.outcome.ticks == FAIL_AT_TICK  # it stopped the trial there
    assert daq.load(path).attrs["complete"]  # closed properly all the same
    assert view_events(path) == []
    # Recorded as the interruption it was, not as a trial that completed.
    assert result.outcome.exit_status == "abort"
    assert result.outcome.reason.startswith("interrupted")
    assert daq.load(path).attrs["outcome"]["exit_status"] == "abort"


def test_the_recorders_failure_still_ends_the_trial(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    written = McapRecorder.sample

    def failing(self: McapRecorder, sample: TickSample) -> None:
        if sample.tick == FAIL_AT_TICK:
            raise RecordingError(self.path, "cannot be written: No space left on device")
        written(self, sample)

    monkeypatch.setattr(McapRecorder, "sample", failing)
    watching = WatchingView()
    path = tmp_path / "t.mcap"
    result = run_trial(SPEC, path, subscribers=[watching])
    assert not result.ok and result.exit_status == "fail"
    assert "No space left on device" in result.reason
    assert result.outcome.ticks == FAIL_AT_TICK
    assert watching.outcomes == [result.outcome]  # the views were stopped too
    frame = daq.load(path)  # what was written before is kept, and closed
    assert frame.attrs["complete"] and len(frame) == FAIL_AT_TICK


def test_a_subscriber_that_is_not_a_view_still_ends_the_trial(tmp_path: Path) -> None:
    class Failing(CollectingSubscriber):
        def sample(self, sample: TickSample) -> None:
            if sample.tick == FAIL_AT_TICK:
                raise ValueError("the collector broke")

    driver = ScriptedDriver(VirtualClock())
    with pytest.raises(ValueError, match="the collector broke"):
        run_trial(SPEC, tmp_path / "t.mcap", driver=driver, subscribers=[Failing()])
    assert not driver.sent[-1].any()  # and the actuators were commanded off


def test_a_trial_without_views_runs_with_the_bare_recorder(tmp_path: Path) -> None:
    recorder, other = McapRecorder(tmp_path / "t.mcap"), CollectingSubscriber()
    assert with_views(recorder, [other]) == [recorder, other]
    view = WatchingView()
    group, rest = with_views(recorder, [view, other])
    assert isinstance(group, ViewGroup) and group.recorder is recorder
    assert group.views == [view] and rest is other
