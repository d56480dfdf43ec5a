"""The thermal budget when the host stalls: on the virtual clock, a saturated 90 degree step
whose host stops for 0.35 s every 0.75 s."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import daq
from daq.analysis.metrics import worst_window_duties
from daq.core.clock import VirtualClock
from daq.core.samples import Outcome, TickSample
from daq.trial.spec import TrialSpec, run_trial

BUDGET = 0.8


class Stalls:
    """Stops the host right after a tick's command went out: the clock jumps ``for_s``
    every ``every_s`` of trial time."""

    def __init__(self, clock: VirtualClock, every_s: float = 0.75, for_s: float = 0.35) -> None:
        self.clock, self.every_s, self.for_s = clock, every_s, for_s
        self.next_s = every_s
        self.count = 0

    def start(self, info: dict[str, Any]) -> None:
        pass

    def sample(self, sample: TickSample) -> None:
        if sample.time_s + sample.lateness_s >= self.next_s:
            self.clock.advance(self.for_s)
            self.next_s += self.every_s
            self.count += 1

    def event(self, time_s: float, kind: str, message: str) -> None:
        pass

    def stop(self, outcome: Outcome) -> None:
        pass


def stalled_step(path: Path, duration_s: float = 45.0) -> tuple[Any, Stalls]:
    spec = TrialSpec(
        reference="step",
        amplitude_deg=90.0,
        step_on_s=0.5,
        step_off_s=duration_s + 1.0,
        duration_s=duration_s,
    )
    clock = VirtualClock()
    stalls = Stalls(clock)
    result = run_trial(spec, path, clock=clock, subscribers=[stalls])
    return result, stalls


@pytest.fixture(scope="module")
def stalled(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any, Stalls]:
    path = tmp_path_factory.mktemp("stalls") / "step.mcap"
    result, stalls = stalled_step(path)
    return result, daq.load(path), stalls


def test_no_window_of_any_coil_exceeds_the_budget_through_the_stalls(
    stalled: tuple[Any, Any, Stalls],
) -> None:
    result, frame, stalls = stalled
    assert result.outcome.exit_status == "success"
    assert stalls.count > 50
    worst = worst_window_duties(frame)
    assert np.all(worst <= BUDGET + 1e-9), worst
    # The budget bit, and the coils still got what it allows.
    assert worst.max() > BUDGET - 0.03
    assert (frame["limit_flags"] & 2).any()


def test_the_stalls_are_counted_and_said(stalled: tuple[Any, Any, Stalls]) -> None:
    result, frame, stalls = stalled
    outcome = result.outcome
    assert outcome.stalls == stalls.count
    assert outcome.longest_stall_s == pytest.approx(0.35)
    assert frame.attrs["outcome"]["stalls"] == stalls.count
    (said,) = [e["message"] for e in frame.attrs["events"] if e["kind"] == "stall"]
    assert f"stalled {stalls.count} time(s), longest 350 ms" in said
    trips = [e for e in frame.attrs["events"] if e["kind"] == "watchdog"]
    assert trips  # each 0.35 s stall outlasts the simulated limb's 0.25 s watchdog


def test_the_worst_window_as_the_budget_charged_it_is_recorded(
    stalled: tuple[Any, Any, Stalls],
) -> None:
    _, frame, _ = stalled
    (said,) = [e["message"] for e in frame.attrs["events"] if e["kind"] == "thermal"]
    charged = float(said.split("coil ")[1].split()[0])
    # The budget's own account errs warm; the recording's is exact.
    assert worst_window_duties(frame).max() - 1e-3 <= charged <= BUDGET + 1e-9


def test_the_report_warns_of_the_stalls(stalled: tuple[Any, Any, Stalls]) -> None:
    from daq.analysis.report import report_row, row_warnings
    from daq.cli.console import summary_lines

    _, frame, stalls = stalled
    row = report_row(frame)
    (warning,) = [w for w in row_warnings(row) if "stalled" in w]
    assert f"stalled {stalls.count} time(s), the longest 350 ms" in warning
    assert any(line.startswith("stalls") and "350 ms" in line for line in summary_lines(row))


def test_the_stalled_trial_replays_bit_for_bit(
    stalled: tuple[Any, Any, Stalls], tmp_path: Path
) -> None:
    """Its thermal cuts included: the replay starts each tick as late as the recorded one
    and keeps room for the recorded limb's hold."""
    from daq.trial.replay import compare_commands, replay_spec

    result, frame, _ = stalled
    replayed = tmp_path / "replayed.mcap"
    run_trial(replay_spec(result.path, {}), replayed)
    again = daq.load(replayed)
    assert (again["limit_flags"] & 2).any()
    assert compare_commands(frame, again).identical
    np.testing.assert_allclose(again["lateness_s"], frame["lateness_s"], atol=1e-9)
