"""run_trial takes built parts and returns how the trial went; daq.trial.runner gathers the
summary the CLI prints."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import daq
from daq.cli.console import summary_lines
from daq.core.clock import VirtualClock
from daq.core.errors import InterruptedByUserError, LinkLostError, TrialEndedError
from daq.testing import CollectingSubscriber, ScriptedDriver
from daq.trial.runner import execute
from daq.trial.spec import TrialResult, TrialSpec, run_trial

SPEC = TrialSpec(duration_s=1.0, reference="step", step_on_s=0.0)


def test_run_trial_takes_a_built_driver_and_returns_the_outcome(tmp_path: Path) -> None:
    clock = VirtualClock()
    driver = ScriptedDriver(clock, signal=lambda t: (10.0 * t, -5.0 * t))
    collected = CollectingSubscriber()
    result = run_trial(SPEC, tmp_path / "t.mcap", driver=driver, subscribers=[collected])
    assert isinstance(result, TrialResult)
    assert result.ok and result.interrupted is None and result.recorded
    assert (result.exit_status, result.outcome.ticks) == ("success", 100)
    assert len(driver.sent) == 101 and not driver.sent[-1].any()  # every tick, then zero
    assert driver.closed == 1 and collected.outcomes == [result.outcome]
    frame = daq.load(result.path)
    assert frame["yaw_deg"].iloc[-1] == pytest.approx(9.9)  # the scripted limb, not the sim


def test_a_failing_link_is_an_outcome_not_an_exception(tmp_path: Path) -> None:
    driver = ScriptedDriver(
        VirtualClock(), fail_at=lambda tick: LinkLostError("gone") if tick == 30 else None
    )
    result = run_trial(SPEC, tmp_path / "t.mcap", driver=driver)
    assert not result.ok and result.interrupted is None
    assert (result.exit_status, result.reason, result.outcome.ticks) == ("link-lost", "gone", 30)


@pytest.fixture
def ctrl_c_deliverable() -> Iterator[None]:
    """Ctrl-C as a terminal delivers it: a suite started in the background inherits SIGINT
    ignored, and then Python (and asyncio) never install their handler for it."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@pytest.mark.parametrize(
    ("sig", "by", "code"), [(signal.SIGINT, "Ctrl-C", 130), (signal.SIGTERM, "SIGTERM", 143)]
)
@pytest.mark.usefixtures("ctrl_c_deliverable")
def test_a_signal_comes_back_as_interrupted(
    tmp_path: Path, sig: signal.Signals, by: str, code: int
) -> None:
    # The signal arrives at tick 40 of a trial on the virtual clock: deterministic.
    def signal_at(tick: int) -> None:
        if tick == 40:
            signal.raise_signal(sig)

    # The loop serves signals when the virtual clock yields: every 8 ticks here.
    driver = ScriptedDriver(VirtualClock(yield_every=8), fail_at=lambda tick: signal_at(tick))
    result = run_trial(SPEC, tmp_path / "t.mcap", driver=driver)
    assert result.interrupted == by and not result.ok
    assert result.exit_status == "abort" and "interrupted" in result.reason
    assert result.recorded and 40 <= result.outcome.ticks < 100
    assert not driver.sent[-1].any() and driver.closed == 1  # commanded off all the same
    again = ScriptedDriver(VirtualClock(yield_every=8), fail_at=lambda tick: signal_at(tick))
    report = execute(SPEC, tmp_path / "u.mcap", driver=again)
    assert report.result.interrupted == by
    with pytest.raises(InterruptedByUserError) as info:
        report.raise_for_outcome()
    assert info.value.exit_code == code and "recording kept" in str(info.value)


@dataclass
class LinkyDriver(ScriptedDriver):
    """A scripted limb that reports link counters at close, as the serial and BLE drivers do."""

    events: list[tuple[str, str]] = field(default_factory=list)

    async def close(self) -> None:
        await super().close()
        self.events.append(
            ("link-stats", "tx_frames=101 rx_frames=28 bad_frames=48 (crc=48) lost_frames=72")
        )

    def drain_events(self) -> list[tuple[str, str]]:
        events, self.events = self.events, []
        return events


def test_the_summary_shows_link_statistics_and_warns_of_bad_frames(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    report = execute(SPEC, tmp_path / "t.mcap", driver=LinkyDriver(VirtualClock()))
    report.raise_for_outcome()  # it completed
    assert report.row["link"] == {
        "tx_frames": 101,
        "rx_frames": 28,
        "bad_frames": 48,
        "lost_frames": 72,
    }
    lines = summary_lines(report.row)
    assert any(
        line.startswith("link") and "bad frames 48" in line and "lost frames 72" in line
        for line in lines
    ), lines
    assert any("48 bad and 72 lost frames" in w for w in report.warnings)
    assert "48 bad and 72 lost frames" in caplog.text


def test_an_early_end_raises_only_when_asked(tmp_path: Path) -> None:
    driver = ScriptedDriver(
        VirtualClock(), fail_at=lambda tick: LinkLostError("gone") if tick == 3 else None
    )
    report = execute(SPEC, tmp_path / "t.mcap", driver=driver)
    assert report.row["exit_status"] == "link-lost" and report.row["reason"] == "gone"
    with pytest.raises(TrialEndedError, match="trial ended early \\(link-lost\\): gone"):
        report.raise_for_outcome()


def test_link_counters_are_json_in_a_csv_report(tmp_path: Path) -> None:
    import csv
    import io
    import json

    from daq.analysis.report import read_reports, render

    execute(SPEC, tmp_path / "t.mcap", driver=LinkyDriver(VirtualClock()))
    frame, unreadable = read_reports([tmp_path])
    assert unreadable == []
    (row,) = csv.DictReader(io.StringIO(render(frame, "csv")))
    assert json.loads(row["link"])["bad_frames"] == 48
