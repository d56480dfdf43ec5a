from __future__ import annotations

import re
from pathlib import Path

import pytest

import daq
from daq.campaign.schedule import builtin_schedules, load_schedule
from daq.core.errors import ConfigError, InputFileError

SCHEDULE = """
[defaults]
controller = "svd-pi"
duration_s = 2

[[trial]]
label = "a"
kp = 1.0

[[trial]]
label = "b"
controller = "open-loop"
reference = "step"
step_on_s = 0.5
step_off_s = 1.5
"""


def test_defaults_apply_and_trials_override(tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(SCHEDULE)
    plan = load_schedule(str(path))
    assert [(t.label, t.controller, t.kp, t.duration_s) for t in plan.trials] == [
        ("a", "svd-pi", 1.0, 2.0),
        ("b", "open-loop", 2.0, 2.0),
    ]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (SCHEDULE.replace("kp = 1.0", "kpp = 1.0"), "trial 1 (a): unknown setting 'kpp'"),
        (SCHEDULE.replace('"open-loop"', '"pid"'), "trial 2 (b): unknown controller 'pid'"),
        (SCHEDULE.replace("step_off_s = 1.5", "step_off_s = 0.1"), "trial 2 (b): step times"),
        ("[defaults]\nkp = 1\n", "no [[trial]]"),
        ("[[trial]\n", "not valid TOML"),
        (SCHEDULE + "\n[extras]\nx = 1\n", "unknown section 'extras'"),
        ("trial = [1, 2]\n", "trial 1: each [[trial]] must be a table"),
        (
            SCHEDULE.replace('label = "a"', 'label = "a"\nsafety = "x"'),
            "trial 1 (a): safety must be a table",
        ),
        (
            SCHEDULE.replace('label = "a"', 'label = "a"\nseed = 1.5'),
            "trial 1 (a): seed must be a whole number",
        ),
        (
            SCHEDULE.replace('label = "a"', 'label = "a"\nrealtime = "false"'),
            "realtime must be true or false",
        ),
        (
            SCHEDULE.replace(
                'label = "b"', 'label = "b"\ndriver_options = { plant = "missing.json" }'
            ),
            "trial 2 (b): missing.json: no such plant file",
        ),
        (SCHEDULE.replace('label = "b"', 'label = "b/../.."'), "may hold only letters"),
    ],
)
def test_every_trial_is_checked_before_anything_runs(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(text)
    with pytest.raises((ConfigError, InputFileError), match=re.escape(message)):
        load_schedule(str(path))


def test_the_paper_campaign_is_shipped() -> None:
    assert "paper-campaign" in builtin_schedules()
    plan = load_schedule("paper-campaign")
    assert len(plan.trials) == 8
    assert {(t.kp, t.period_s) for t in plan.trials if t.reference == "paper"} == {
        (0.5, 120),
        (0.5, 60),
        (2.0, 120),
        (2.0, 60),
        (2.0, 30),
        (2.0, 15),
    }
    with pytest.raises(ConfigError, match="unknown schedule"):
        load_schedule("no-such-plan")


def test_a_folder_with_a_schedules_name_does_not_hide_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The checkout itself has a controllers/ package beside the built-in controllers schedule.
    (tmp_path / "controllers").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_schedule("controllers").source == "built-in schedule controllers"


def test_schedule_runs_every_trial_and_reports(cli, tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(SCHEDULE)
    dry = cli("schedule", path, "--dry-run", "--out", tmp_path / "runs")
    assert dry.code == 0 and "2 trials, all valid" in dry.out
    assert not (tmp_path / "runs").exists()
    result = cli("schedule", path, "--out", tmp_path / "runs", "--rest", "0.05")
    assert result.code == 0, result.err
    assert result.err.count("resting 0.05 s so the coils cool") == 1  # between the two trials
    recordings = sorted((tmp_path / "runs").glob("*.mcap"))
    assert len(recordings) == 2
    assert {daq.load(r).attrs["trial"]["spec"]["label"] for r in recordings} == {"a", "b"}


def test_a_trial_that_ends_early_stops_the_schedule(cli, tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    # The angle limit below the step target aborts the first trial.
    aborting = (
        'label = "a"\nreference = "step"\nstep_on_s = 0.1\nstep_off_s = 1.9\n'
        "safety = { angle_limit_deg = 5.0 }"
    )
    path.write_text(SCHEDULE.replace('label = "a"', aborting))
    result = cli("schedule", path, "--out", tmp_path / "runs")
    assert result.code == 1
    assert "stopped after trial 1 of 2" in result.err and "angle limit" in result.err
    assert len(list((tmp_path / "runs").glob("*.mcap"))) == 1
