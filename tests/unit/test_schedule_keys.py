"""Schedule keys: every one listed by ``daq schedule --keys`` and the docs, an unknown one
named with its line and the nearest valid key, and ``--dry-run`` showing effective values."""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Callable
from pathlib import Path

import msgspec
import pytest

from daq.campaign.schedule import DriverKeys, RunKeys, keys_markdown, load_schedule
from daq.core.errors import ConfigError
from daq.core.safety import SafetyLimits
from daq.core.settings import driver_options
from daq.drivers import DRIVERS
from daq.trial.spec import TrialSpec
from tests.support import REPO, CliResult, assert_one_clear_line, docs_figures

Cli = Callable[..., CliResult]

PLAN = """\
# a plan
[defaults]
controller = "svd-pi"
duration_s = 2

[[trial]]
label = "a"
kp = 1.0

[[trial]]
label = "b"
reference = "step"
step_on_s = 0.5
"""


def every_key_name() -> set[str]:
    names = {info.name for info in msgspec.structs.fields(TrialSpec)}
    names |= {f"safety.{limit.name}" for limit in dataclasses.fields(SafetyLimits)}
    names |= {
        info.name for struct in (DriverKeys, RunKeys) for info in msgspec.structs.fields(struct)
    }
    return names


def test_keys_lists_every_field_with_type_default_and_meaning(cli: Cli) -> None:
    result = cli("schedule", "--keys")
    assert result.code == 0, result.err
    listed = {}
    for line in result.out.splitlines():
        name, kind, default, meaning = re.split(r"\s{2,}", line.strip(), maxsplit=3)
        listed[name] = (kind, default, meaning)
    assert set(listed) == every_key_name()
    assert all(meaning.strip() for _, _, meaning in listed.values())
    assert listed["kp"][:2] == ("number", "2")
    assert listed["seed"][:2] == ("integer", "0")
    assert listed["safety.angle_limit_deg"][1] == "150"
    assert listed["repeat"][:2] == ("integer", "1")


def test_driver_keys_cover_the_options_users_set() -> None:
    # "backend" and "emulated_link" come from DAQ_BLE_BACKEND and DAQ_BLE_EMULATED_LINK:
    # the CLI sets those; every other option a driver takes must be a key of its own.
    options = {option for kind in DRIVERS.values() for option in kind.options}
    assert options - {"backend", "emulated_link"} == {
        info.name for info in msgspec.structs.fields(DriverKeys)
    }


def test_the_docs_show_every_key() -> None:
    page = (REPO / "docs" / "guide" / "schedules.md").read_text(encoding="utf-8")
    section = page.split("# Schedules", 1)[1].split("\n## ", 1)[0]
    rendered = docs_figures().render(section)
    table = "\n".join(line for line in rendered.splitlines() if line.startswith("|"))
    expected = keys_markdown()
    assert table == expected, "the schedules page should show the keys' table from the code"
    assert {line.split("`")[1] for line in expected.splitlines()[2:]} == every_key_name()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            ("duration_s = 2", "duration = 2"),
            "line 4: [defaults]: unknown setting 'duration'; did you mean 'duration_s'?",
        ),
        (
            ("kp = 1.0", "kpp = 1.0"),
            "line 8: trial 1 (a): unknown setting 'kpp'; did you mean 'kp'?",
        ),
        (
            ("step_on_s = 0.5", "step_on_s = 0.5\nsafety = { angle_limit = 5 }"),
            "line 14: trial 2 (b): unknown safety limit 'angle_limit'; "
            "did you mean 'angle_limit_deg'?",
        ),
        (
            ("step_on_s = 0.5", "step_on_s = 0.5\n\n[trial.safety]\nstal_s = 5"),
            "line 16: trial 2 (b): unknown safety limit 'stal_s'; did you mean 'stall_s'?",
        ),
        (
            ("kp = 1.0", "repeats = 2"),
            "line 8: trial 1 (a): unknown setting 'repeats'; did you mean 'repeat'?",
        ),
        (("kp = 1.0", "zzz = 2"), "unknown setting 'zzz'; daq schedule --keys lists them"),
    ],
)
def test_an_unknown_key_names_its_line_and_the_nearest_key(
    tmp_path: Path, change: tuple[str, str], message: str
) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(PLAN.replace(*change))
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_schedule(str(path))


def test_an_unknown_key_is_one_clear_line_from_the_cli(cli: Cli, tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(PLAN.replace("duration_s = 2", "duration = 2"))
    assert_one_clear_line(
        cli("schedule", path, "--dry-run"),
        f"{path}: line 4: [defaults]: unknown setting 'duration'; did you mean 'duration_s'?",
    )


def test_faults_and_driver_options_are_keys_of_their_own(tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(
        PLAN.replace("kp = 1.0", 'kp = 1.0\nfaults = ["stall@1", "drop=0.1"]\nplant_sample = 2')
    )
    first = load_schedule(str(path)).runs[0].spec
    assert first.driver_options == {"faults": ["stall@1", "drop=0.1"], "plant_sample": 2}
    for text, problem in [
        ('faults = ["stall@x"]', "fault 'stall@x': 'x' is not a number"),
        ("faults = 3", "faults: expected"),
        (
            'faults = ["drop=0.1"]\ndriver_options = { faults = ["drop=0.2"] }',
            "faults is given both",
        ),
        ('port = "/dev/ttyACM0"', "driver 'sim' does not take option 'port'"),
    ]:
        path.write_text(PLAN.replace("kp = 1.0", text))
        with pytest.raises(ConfigError, match=re.escape(problem)):
            load_schedule(str(path))


def test_a_fault_set_in_a_schedule_reaches_the_trial(cli: Cli, tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(PLAN.replace("kp = 1.0", 'kp = 1.0\nduration_s = 4\nfaults = ["stall@0.5"]'))
    result = cli("schedule", path, "--out", tmp_path / "runs", "--keep-going")
    assert result.code == 1
    rows = [
        json.loads(line) for line in (tmp_path / "runs" / "manifest.jsonl").read_text().splitlines()
    ]
    assert [(row["label"], row["outcome"]) for row in rows] == [("a", "abort"), ("b", "success")]
    assert "froze" in rows[0]["reason"] or "stall" in rows[0]["reason"], rows[0]["reason"]


def test_repeat_expands_into_labelled_runs_with_their_own_seeds(tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(PLAN.replace("kp = 1.0", "kp = 1.0\nrepeat = 3\nseed = 7"))
    plan = load_schedule(str(path))
    assert [(run.spec.label, run.spec.seed, run.repetition) for run in plan.runs] == [
        ("a-r1", 7, 1),
        ("a-r2", 8, 2),
        ("a-r3", 9, 3),
        ("b", 0, None),
    ]
    path.write_text(PLAN.replace("duration_s = 2", "duration_s = 2\nrepeat = 2"))
    assert [run.spec.label for run in load_schedule(str(path)).runs] == [
        "a-r1",
        "a-r2",
        "b-r1",
        "b-r2",
    ]
    for bad, problem in [
        ("repeat = 0", "repeat must be a whole number from 1"),
        ("repeat = 1.5", "repeat: expected `int`"),
    ]:
        path.write_text(PLAN.replace("kp = 1.0", bad))
        with pytest.raises(ConfigError, match=re.escape(problem)):
            load_schedule(str(path))


def test_dry_run_shows_the_effective_value_of_every_setting(cli: Cli, tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(PLAN)
    result = cli("schedule", path, "--dry-run", "--json")
    assert result.code == 0, result.err
    runs = json.loads(result.out)["runs"]
    a, b = runs
    # Every key a schedule may set is there, nested tables included.
    flat = set(a) | {f"safety.{limit}" for limit in a["safety"]} | set(a["driver_options"])
    assert (
        every_key_name()
        - set(driver_options("serial") + driver_options("ble"))
        - {
            "faults",
            "plant",
            "plant_sample",
            "recording",
        }
        <= flat
    )
    assert a["plant_units"] == "calibrated" and a["plant_matrix_deg"] is not None
    assert (a["amplitude_deg"], a["period_s"], a["step_on_s"]) == (45.0, 20.0, None)  # figure8
    assert (b["amplitude_deg"], b["step_on_s"], b["step_off_s"]) == (30.0, 0.5, 16.8)
    assert b["step_window_start_s"] == pytest.approx(0.7) and b["period_s"] is None
    assert a["driver_options"] == {
        "plant": "built-in (calibrated)",
        "plant_sample": 0,
        "faults": [],
        "disturbance": [],
    }
    assert a["rest_before_s"] == 0.0 and a["repeat"] == 1
    table = cli("schedule", path, "--dry-run")
    assert table.code == 0
    assert "plant_units=calibrated" in table.out and "amplitude_deg=30.0" in table.out
    assert "step_off_s=16.8" in table.out and "safety.input_limit=1.0" in table.out
    assert "null" not in table.out
