"""The settings table is the one declaration of every trial setting: ``daq run``'s options,
the schedule keys, ``daq schedule --keys`` and the range checks all come from it."""

from __future__ import annotations

import dataclasses
import re
import typing
from collections.abc import Callable
from pathlib import Path

import msgspec
import pytest
import typer

from daq.campaign.keys import DriverKeys, RunKeys, schedule_keys
from daq.cli import app
from daq.core.errors import SettingError
from daq.core.safety import SafetyLimits
from daq.core.settings import SETTINGS, check, option_of, schedule_settings, settings_in
from daq.trial.spec import TrialSpec
from tests.support import CliResult, assert_one_clear_line

Cli = Callable[..., CliResult]


def run_command() -> typing.Any:
    # By attribute: typer may carry its own copy of click.
    group: typing.Any = typer.main.get_command(app)
    return group.commands["run"]


def test_every_daq_run_option_is_a_row_of_the_table() -> None:
    options = {
        param.name: param
        for param in run_command().params
        if type(param).__name__.endswith("Option")
    }
    rows = {row.parameter: row for row in SETTINGS if row.option is not None}
    assert set(options) == set(rows)
    for name, option in options.items():
        row = rows[name]
        assert option.opts[0] == row.option, name
        assert option.secondary_opts == [], f"{row.option} has a --no- twin"
        assert (row.short in option.opts) if row.short else len(option.opts) == 1, name
        assert option.help == row.help, name


def test_every_schedule_key_and_keys_line_is_a_row_of_the_table(cli: Cli) -> None:
    rows = schedule_settings()
    assert [key.name for key in schedule_keys()] == [row.key for row in rows]
    assert [key.meaning for key in schedule_keys()] == [row.help for row in rows]
    listed = [
        re.split(r"\s{2,}", line.strip(), maxsplit=3)
        for line in cli("schedule", "--keys").out.splitlines()
    ]
    assert [(name, meaning) for name, _, _, meaning in listed] == [
        (row.key, row.help) for row in rows
    ]


def test_the_table_and_the_records_it_fills_hold_the_same_settings() -> None:
    spec_fields = {info.name: info for info in msgspec.structs.fields(TrialSpec)}
    assert {row.key for row in settings_in("spec")} == set(spec_fields)
    for row in settings_in("spec"):
        field = spec_fields[row.key]
        default = (
            field.default_factory()
            if field.default_factory is not msgspec.NODEFAULT
            else field.default
        )
        if row.key != "safety":
            assert default == row.default, row.key
    limits = {f.name: f for f in dataclasses.fields(SafetyLimits)}
    assert {row.name for row in settings_in("safety")} == set(limits)
    for row in settings_in("safety"):
        assert limits[row.name].default == row.default, row.key
    hints = typing.get_type_hints(RunKeys)
    run_fields = {info.name: info for info in msgspec.structs.fields(RunKeys)}
    assert {row.name for row in settings_in("run")} == set(run_fields)
    for row in settings_in("run"):
        assert run_fields[row.name].default == row.default and hints[row.name] == row.kind
    assert {info.name for info in msgspec.structs.fields(DriverKeys)} == {
        row.name for row in settings_in("driver")
    }


@pytest.mark.parametrize(
    ("key", "value", "problem"),
    [
        ("kp", -1.0, "must be a number from 0 to 1000, got -1"),
        ("safety.input_limit", 2.0, "must be a duty in (0, 1], got 2"),
        ("rate_hz", 20_000.0, "must be a positive number of Hz (at most 10000), got 20000"),
        ("duration_s", float("nan"), "must be finite, got nan"),
        ("repeat", 0, "must be a whole number from 1 to 1000, got 0"),
        ("seed", -3, "must be a whole number >= 0, got -3"),
    ],
)
def test_a_value_out_of_range_is_a_setting_error_named_by_its_key(
    key: str, value: float, problem: str
) -> None:
    with pytest.raises(SettingError) as caught:
        check(key, value)
    assert (caught.value.key, caught.value.problem) == (key, problem)
    assert str(caught.value) == f"{key} {problem}"
    assert caught.value.worded(option_of).startswith(option_of(key) + " ")


@pytest.mark.parametrize(
    ("option", "value", "key"),
    [
        ("--max-duty", "1.5", "input_limit"),
        ("--thermal-max-duty", "0", "thermal_max_mean_duty"),
        ("--rate", "0", "rate_hz"),
        ("--seed", "-1", "seed"),
    ],
)
def test_one_range_is_worded_as_each_front_end_names_it(
    cli: Cli, tmp_path: Path, option: str, value: str, key: str
) -> None:
    line = assert_one_clear_line(cli("run", "--out", tmp_path / "o", option, value))
    assert line.startswith(f"error: {option} must be ")
    plan = tmp_path / "plan.toml"
    where = "[trial.safety]\n" if key in {row.name for row in settings_in("safety")} else ""
    plan.write_text(f"[[trial]]\nduration_s = 1\n{where}{key} = {value}\n")
    line = assert_one_clear_line(cli("schedule", plan, "--dry-run"))
    assert f"{key} must be " in line and option not in line, line


def test_every_trial_setting_of_the_table_is_a_sweep_axis() -> None:
    from daq.campaign.gridplan import _check_axis
    from daq.core.errors import InputFileError

    for row in settings_in("spec", "safety"):
        if row.key in ("safety", "driver_options"):
            with pytest.raises(InputFileError, match="is a table"):
                _check_axis(row.key, "plan.toml", "grid")
        else:
            _check_axis(row.key, "plan.toml", "grid")
    for key in ("repeat", "out", "port", "safety.max_duty"):
        with pytest.raises(InputFileError):
            _check_axis(key, "plan.toml", "grid")
