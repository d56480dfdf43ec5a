from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import daq
from daq.core.clock import VirtualClock
from daq.core.samples import Outcome, TickSample
from daq.trial.replay import compare_commands, replay_spec
from daq.trial.spec import TrialSpec, run_trial


@pytest.fixture(scope="module")
def original(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "original.mcap"
    run_trial(
        TrialSpec(reference="step", step_on_s=1.0, step_off_s=6.0, duration_s=8.0, seed=4), path
    )
    return path


def test_a_bare_replay_reproduces_the_recorded_commands_exactly(
    original: Path, tmp_path: Path
) -> None:
    replayed = tmp_path / "replayed.mcap"
    run_trial(replay_spec(original, {}), replayed)
    diff = compare_commands(daq.load(original), daq.load(replayed))
    assert diff.identical
    assert diff.ticks_compared == 800
    assert max(diff.max_abs.values()) <= 1e-9
    # ... and it is scored as the same kind of trial.
    assert daq.load(replayed).attrs["trial"]["reference"]["kind"] == "step"


def test_a_changed_setting_shows_where_the_commands_part(original: Path, tmp_path: Path) -> None:
    replayed = tmp_path / "ki.mcap"
    run_trial(replay_spec(original, {"ki": 1.5 * 1.01}), replayed)
    diff = compare_commands(daq.load(original), daq.load(replayed))
    assert not diff.identical
    # Tustin's D_d = D + (T/2)·B carries K_I, so even the first tick differs, a little.
    assert diff.first_tick == 0
    assert 1e-6 < max(diff.max_abs.values()) < 0.05
    assert diff.first_field in ("u1", "u2", "u1_unsaturated", "u2_unsaturated")
    assert "diverges from tick" in diff.describe()


def test_replay_reproduces_skipped_ticks(tmp_path: Path) -> None:
    clock = VirtualClock()

    class SlowWriter:
        """Makes ticks 50 and 120 take 2.5 periods, as a stalled disk would."""

        def start(self, info: dict[str, Any]) -> None: ...
        def event(self, time_s: float, kind: str, message: str) -> None: ...
        def stop(self, outcome: Outcome) -> None: ...

        def sample(self, sample: TickSample) -> None:
            if sample.tick in (50, 120):
                clock.advance(0.025)

    original = tmp_path / "gappy.mcap"
    run_trial(TrialSpec(duration_s=3.0), original, clock=clock, subscribers=[SlowWriter()])
    ticks = daq.load(original)["tick"].to_numpy()
    assert 51 not in ticks and 121 not in ticks
    replayed = tmp_path / "gappy-replay.mcap"
    run_trial(replay_spec(original, {}), replayed)
    again = daq.load(replayed)
    np.testing.assert_array_equal(again["tick"], ticks)
    assert compare_commands(daq.load(original), again).identical
    assert again.attrs["outcome"]["overruns"] == daq.load(original).attrs["outcome"]["overruns"]


def test_the_replay_command(cli, original: Path, tmp_path: Path) -> None:
    same = cli(
        "run", "--driver", "replay", "--from", original, "--out", tmp_path / "a.mcap", "--json"
    )
    assert same.code == 0, same.err
    assert json.loads(same.out)["replay"]["identical"] is True
    changed = cli(
        "run",
        "--driver",
        "replay",
        "--from",
        original,
        "-c",
        "diag-pi",
        "--out",
        tmp_path / "b.mcap",
        "--json",
    )
    report = json.loads(changed.out)
    assert report["controller"] == "diag-pi" and report["replay"]["identical"] is False
    text = cli(
        "run", "--driver", "replay", "--from", original, "--kp", "3", "--out", tmp_path / "c.mcap"
    )
    assert "replay" in text.out and "diverges from tick" in text.out


def test_replay_refuses_options_it_cannot_honour(cli, original: Path, tmp_path: Path) -> None:
    for args in (["-t", "paper"], ["--seed", "3"], ["--port", "/dev/x"], ["--realtime"]):
        result = cli(
            "run", "--driver", "replay", "--from", original, "--out", tmp_path / "x.mcap", *args
        )
        assert result.code == 1, args
        assert "replay follows the recording" in result.err and args[0] in result.err
    missing = cli("run", "--driver", "replay", "--out", tmp_path / "y.mcap")
    assert missing.code == 1 and "--from" in missing.err
    absent = cli(
        "run", "--driver", "replay", "--from", tmp_path / "nope.mcap", "--out", tmp_path / "z.mcap"
    )
    assert absent.code == 1 and "no such recording" in absent.err
    assert not any(tmp_path.glob("[xyz].mcap"))


def test_a_trial_that_ended_early_replays_to_the_same_end(tmp_path: Path) -> None:
    from daq.core.safety import SafetyLimits

    original = tmp_path / "aborted.mcap"
    limits = SafetyLimits(angle_limit_deg=20.0)
    spec = TrialSpec(reference="step", step_on_s=0.5, step_off_s=6.0, duration_s=8.0, safety=limits)
    run_trial(spec, original)
    recorded = daq.load(original)
    assert recorded.attrs["outcome"]["exit_status"] == "abort"
    assert 50 < len(recorded) < 800
    replayed = tmp_path / "aborted-replay.mcap"
    run_trial(replay_spec(original, {}), replayed)
    again = daq.load(replayed)
    assert compare_commands(recorded, again).identical
    # Every recorded tick is replayed; the reading that stopped the original never made it
    # into the recording, so the replay itself runs to the end of the data.
    assert len(again) == len(recorded)
    assert again.attrs["outcome"]["exit_status"] == "success"


def test_a_replay_that_runs_no_tick_says_so(cli, original: Path, tmp_path: Path) -> None:
    result = cli(
        "run",
        "--driver",
        "replay",
        "--from",
        original,
        "--angle-limit",
        "0.001",
        "--out",
        tmp_path / "none.mcap",
    )
    assert result.code == 1 and "Traceback" not in result.err
    assert "no tick of the recording's 800 was replayed" in result.out
