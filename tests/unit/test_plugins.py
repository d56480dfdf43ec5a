"""Controller plug-ins: the installed test plug-in (tests/plugins/daq-example-controller)
through every path a built-in takes, and broken plug-ins (in-process fake entry points)
that must fail in one clear line with the coils off and the recording kept."""

from __future__ import annotations

import asyncio
import json
import re
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import controllers
import daq
import daq.cli.run
from controllers import Command, ControllerSettings, controller_names, find_controller
from controllers.base import SETTING_NAMES, Vector
from daq.campaign.sweep import InlineExecutor, load_sweep, parse_plan, run_sweep
from daq.cli import choices
from daq.core.clock import VirtualClock
from daq.core.errors import ConfigError, PluginError
from daq.core.loop import LoopSettings, TimingLoop
from daq.core.references import make_reference
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.core.settings import CONTROLLER_SETTING_KEYS
from daq.testing import CollectingSubscriber, ScriptedDriver
from daq.trial.plugins import build_controller
from daq.trial.spec import TrialSpec
from tests.support import (
    EXAMPLE_CONTROLLER,
    EXAMPLE_PLUGIN,
    REPO,
    FakeEntryPoint,
    assert_one_clear_line,
    require_example_plugin,
)

BROKEN = "daq-broken-controller 9.9"
"""The package every fake entry point below claims to come from."""

FAILING_TICK = 50


@pytest.fixture
def example() -> str:
    """The test plug-in's version; the test fails, saying how to install it, without it."""
    return require_example_plugin()


def install(monkeypatch: pytest.MonkeyPatch, *fakes: FakeEntryPoint) -> None:
    """Add entry points beside the really installed ones: to the registry, and to the
    choices of ``daq run -c`` (made once, when the CLI is imported: made again here)."""
    real = controllers.plugin_entry_points()
    monkeypatch.setattr(controllers, "plugin_entry_points", lambda: (*real, *fakes))
    plugins = controller_names()[len(controllers.CONTROLLERS) :]
    offered = daq.cli.run.CHOICES | {"controllers": choices.controller_choices(list(plugins))}
    monkeypatch.setattr(daq.cli.run.run, "__signature__", daq.cli.run.options_signature(offered))


# -- plug-ins the fake entry points name ----------------------------------------------------


class FailsAtTick:
    """Works, then raises in its step: a plug-in with a bug that shows mid-trial."""

    settings_used = ("input_limit",)

    def __init__(self, settings: ControllerSettings) -> None:
        self.ticks = 0

    def compute(self, reference: Vector, measurement: Vector) -> Command:
        if self.ticks == FAILING_TICK:
            raise ZeroDivisionError("float division by zero")
        self.ticks += 1
        return Command(np.array([0.5, -0.5]), np.array([0.5, -0.5]))

    def update(self, applied: Vector) -> None:
        pass

    def reset(self) -> None:
        self.ticks = 0

    def describe(self) -> dict[str, Any]:
        return {"name": "fails-at-tick"}


class ReturnsATuple(FailsAtTick):
    def compute(self, reference: Vector, measurement: Vector) -> Command:
        return (0.1, 0.1)  # type: ignore[return-value]


class FailsToBuild(FailsAtTick):
    def __init__(self, settings: ControllerSettings) -> None:
        raise RuntimeError("no calibration file")


class DescribesAnArray(FailsAtTick):
    def describe(self) -> dict[str, Any]:
        return {"gains": np.ones(2)}


class UndeclaredSettings:
    """A controller class without settings_used."""


class UnknownSetting(FailsAtTick):
    settings_used = ("gain_schedule",)


class NoUpdate:
    settings_used = ()

    def __init__(self, settings: ControllerSettings) -> None:
        pass

    def compute(self, reference: Vector, measurement: Vector) -> Command:
        return Command(np.zeros(2), np.zeros(2))

    def reset(self) -> None:
        pass

    def describe(self) -> dict[str, Any]:
        return {}


HERE = __name__


def fake(name: str, attribute: str) -> FakeEntryPoint:
    return FakeEntryPoint(name, f"{HERE}:{attribute}")


# -- the installed example plug-in ------------------------------------------------------------


def test_daq_controllers_lists_the_plugin_with_its_settings_and_package(cli, example) -> None:
    result = cli("controllers", "--json")
    assert result.code == 0, result.err
    rows = {row["name"]: row for row in json.loads(result.out)}
    assert list(rows) == [*controllers.CONTROLLERS, EXAMPLE_CONTROLLER]
    plugin = rows[EXAMPLE_CONTROLLER]
    assert (plugin["package"], plugin["version"], plugin["builtin"]) == (
        EXAMPLE_PLUGIN,
        example,
        False,
    )
    # What the plug-in declares (kp, plant, input_limit), as the trial spec names them.
    assert [(s["key"], s["option"], s["default"]) for s in plugin["settings"]] == [
        ("kp", "--kp", 2.0),
        ("plant_units", "--plant-units", "default"),
        ("plant_axes", "--plant-axes", "lab"),
        ("plant_matrix_deg", "--plant-matrix", None),
        ("safety.input_limit", "--max-duty", 1.0),
    ]
    daq_version = version("daq")
    for name in controllers.CONTROLLERS:
        assert (rows[name]["package"], rows[name]["version"]) == ("daq", daq_version)
    assert "--pairing" in [s["option"] for s in rows["diag-pi"]["settings"]]
    assert "--kp" not in [s["option"] for s in rows["open-loop"]["settings"]]
    table = cli("controllers")
    assert table.code == 0 and table.err == ""
    lines = [" ".join(line.split()) for line in table.out.splitlines()]
    assert f"{EXAMPLE_CONTROLLER} {EXAMPLE_PLUGIN} {example} (plug-in)" in lines
    assert "--kp 2  --plant-units default" in table.out


def test_the_plugin_is_a_choice_of_daq_run(cli, example, monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")
    out = cli("run", "--help").out
    assert f"<svd-hanus|svd-pi|diag-pi|open-loop|{EXAMPLE_CONTROLLER}>" in out


def test_a_plugin_trial_runs_in_the_loop_and_records_its_package(
    cli, example, tmp_path: Path
) -> None:
    out = tmp_path / "x.mcap"
    result = cli("run", "-c", EXAMPLE_CONTROLLER, "--duration", "2", "--out", out, "-q")
    assert result.code == 0, result.err
    frame = daq.load(out)
    trial = frame.attrs["trial"]
    assert trial["controller_package"] == {"name": EXAMPLE_PLUGIN, "version": example}
    assert trial["spec"]["controller"] == EXAMPLE_CONTROLLER
    assert frame.attrs["outcome"]["exit_status"] == "success" and len(frame) == 200
    # Every recorded command is the plug-in's law on the recorded reference and measurement.
    law = find_controller(EXAMPLE_CONTROLLER).factory(TrialSpec().controller_settings())
    columns = ["reference_yaw_deg", "reference_pitch_deg", "yaw_deg", "pitch_deg"]
    recorded = frame[[*columns, "u1_unsaturated", "u2_unsaturated"]].to_numpy(dtype=float)
    for r_yaw, r_pitch, yaw, pitch, u1, u2 in recorded[::37]:
        command = law.compute(np.array([r_yaw, r_pitch]), np.array([yaw, pitch]))
        assert np.allclose(command.unsaturated, [u1, u2])
    assert trial["controller"]["law"] == "u = N(G^-1 * (r + kp*(r - y)))"


def test_a_plugin_recording_replays_exactly(cli, example, tmp_path: Path) -> None:
    original, replayed = tmp_path / "a.mcap", tmp_path / "b.mcap"
    run = ("-c", EXAMPLE_CONTROLLER, "--kp", "0.5", "-t", "step", "--step-on", "0.5", "-d", "2")
    assert cli("run", *run, "--out", original, "-q").code == 0
    result = cli("run", "--driver", "replay", "--from", original, "--out", replayed, "--json")
    assert result.code == 0, result.err
    assert json.loads(result.out)["replay"]["identical"] is True
    trial = daq.load(replayed).attrs["trial"]
    assert trial["spec"]["controller"] == EXAMPLE_CONTROLLER and trial["spec"]["kp"] == 0.5
    assert trial["controller_package"] == {"name": EXAMPLE_PLUGIN, "version": example}


def test_a_builtin_trial_records_daq_and_its_version(cli, tmp_path: Path) -> None:
    out = tmp_path / "b.mcap"
    assert cli("run", "-c", "svd-pi", "-d", "1", "--out", out, "-q").code == 0
    package = daq.load(out).attrs["trial"]["controller_package"]
    assert package == {"name": "daq", "version": version("daq")}


def test_schedules_and_sweeps_resolve_plugins(cli, example, tmp_path: Path) -> None:
    schedule = tmp_path / "plan.toml"
    schedule.write_text(
        '[defaults]\nduration_s = 1\n\n[[trial]]\ncontroller = "feedforward-p"\nkp = 0.5\n'
    )
    result = cli("schedule", schedule, "--out", tmp_path / "runs", "--rest", "0")
    assert result.code == 0, result.err
    (recording,) = (tmp_path / "runs").glob("*.mcap")
    trial = daq.load(recording).attrs["trial"]
    assert trial["controller_package"]["name"] == EXAMPLE_PLUGIN
    assert trial["controller"]["kp"] == 0.5
    plan = (
        '[trial]\nreference = "step"\nstep_on_s = 0.2\nduration_s = 1\n'
        f'[grid]\ncontroller = ["svd-pi", "{EXAMPLE_CONTROLLER}"]\n[stability]\nbeta = "off"\n'
    )
    summary = run_sweep(parse_plan(plan, "p", "p.toml"), tmp_path / "s", InlineExecutor())
    assert (summary.ran, summary.failed) == (2, 0)
    rows = load_sweep(tmp_path / "s")
    assert list(rows["controller"]) == ["svd-pi", EXAMPLE_CONTROLLER]
    assert set(rows["outcome"]) == {"success"}
    assert rows["yaw_error_deg"].nunique() == 2  # two laws, two different trials


def test_an_unknown_name_lists_the_plugins_too(example) -> None:
    with pytest.raises(ConfigError, match=f"unknown controller 'pid'; .*{EXAMPLE_CONTROLLER}"):
        TrialSpec(controller="pid")


def test_every_shared_setting_comes_from_the_spec_keys_listed_for_it() -> None:
    assert set(CONTROLLER_SETTING_KEYS) == set(SETTING_NAMES)
    base = TrialSpec(driver="serial", plant_units="si").controller_settings()
    changed: dict[str, dict[str, Any]] = {
        "kp": {"kp": 0.7},
        "ki": {"ki": 0.3},
        "pi_form": {"pi_form": "parallel"},
        "rate_hz": {"rate_hz": 50.0},
        "discretisation": {"discretisation": "zoh"},
        "plant": {"plant_axes": "paper"},
        "input_limit": {"safety": SafetyLimits(input_limit=0.5)},
        "pairing": {"pairing": "u2,u1"},
    }
    for setting, keys in CONTROLLER_SETTING_KEYS.items():
        change = changed[setting]
        assert {key.split(".")[0] for key in keys} >= set(change), setting
        settings = TrialSpec(driver="serial", plant_units="si", **change).controller_settings()
        assert getattr(settings, setting) != getattr(base, setting), setting


def test_without_the_test_plugin_its_tests_fail_saying_how_to_install_it(monkeypatch) -> None:
    import importlib.metadata

    def not_installed(name: str) -> str:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    with pytest.raises(
        pytest.fail.Exception, match=f"pip install -e tests/plugins/{EXAMPLE_PLUGIN}"
    ):
        require_example_plugin()


# -- broken plug-ins ----------------------------------------------------------------------------


def test_a_plugin_that_fails_to_import_is_one_line_and_nothing_else_breaks(
    cli, monkeypatch, tmp_path: Path
) -> None:
    install(monkeypatch, FakeEntryPoint("lost", "daq_no_such_module:Controller"))
    out = tmp_path / "x.mcap"
    result = cli("run", "-c", "lost", "--duration", "2", "--out", out)
    assert_one_clear_line(
        result, "controller plug-in 'lost'", BROKEN, "failed to import", "ModuleNotFoundError"
    )
    assert not out.exists()
    listed = cli("controllers")
    assert listed.code == 1
    assert listed.err.splitlines() == [
        f"error: controller plug-in 'lost' from {BROKEN}: 'daq_no_such_module:Controller' "
        "failed to import: ModuleNotFoundError: No module named 'daq_no_such_module'"
    ]
    assert "svd-hanus" in listed.out and "lost" not in listed.out
    assert cli("run", "-c", "svd-hanus", "-d", "1", "--out", tmp_path, "-q").code == 0
    schedule = tmp_path / "plan.toml"
    schedule.write_text('[[trial]]\ncontroller = "lost"\nduration_s = 1\n')
    planned = cli("schedule", schedule, "--out", tmp_path / "runs")
    assert_one_clear_line(planned, "controller plug-in 'lost'", BROKEN, "failed to import")
    assert not (tmp_path / "runs").exists()


def test_a_plugin_whose_step_raises_ends_the_trial_off_with_the_recording_kept(
    cli, monkeypatch, tmp_path: Path
) -> None:
    install(monkeypatch, fake("fails-at-tick", "FailsAtTick"))
    out = tmp_path / "x.mcap"
    result = cli("run", "-c", "fails-at-tick", "--duration", "2", "--out", out, "-q")
    line = assert_one_clear_line(
        result,
        "trial ended early (fail)",
        f"controller plug-in 'fails-at-tick' from {BROKEN}",
        "compute() raised ZeroDivisionError: float division by zero",
        f"recording kept: {out}",
    )
    assert "internal error" not in line
    frame = daq.load(out)
    assert frame.attrs["complete"] and len(frame) == FAILING_TICK
    assert list(frame["tick"]) == list(range(FAILING_TICK))
    assert (frame["u1"] == 0.5).all()  # the plug-in drove the limb up to its failure
    outcome = frame.attrs["outcome"]
    assert outcome["exit_status"] == "fail" and "ZeroDivisionError" in outcome["reason"]
    kinds = [event["kind"] for event in frame.attrs["events"]]
    assert kinds[-2:] == ["actuators", "stop"]
    assert frame.attrs["trial"]["controller_package"] == {
        "name": "daq-broken-controller",
        "version": "9.9",
    }


def test_the_last_command_after_a_plugin_failure_is_zero(monkeypatch) -> None:
    install(monkeypatch, fake("fails-at-tick", "FailsAtTick"))
    spec = TrialSpec(controller="fails-at-tick", duration_s=2.0, driver="serial")
    clock = VirtualClock()
    driver = ScriptedDriver(clock)
    collector = CollectingSubscriber()
    loop = TimingLoop(
        driver,
        spec.make_controller(),
        make_reference("figure8"),
        clock,
        LoopSettings(100.0, 2.0),
        SafetyMonitor(SafetyLimits(), 0.01),
        [collector],
    )
    outcome = asyncio.run(loop.run({}))
    assert outcome.exit_status == "fail" and outcome.ticks == FAILING_TICK
    assert len(driver.sent) == FAILING_TICK + 1  # every tick's command, then the zero
    assert np.array_equal(driver.sent[-1], np.zeros(2)) and driver.closed == 1
    assert np.array_equal(driver.sent[-2], [0.5, -0.5])
    assert collector.outcomes == [outcome]


@pytest.mark.parametrize(
    ("attribute", "fragments"),
    [
        ("UndeclaredSettings", ["does not declare settings_used", "kp, ki"]),
        ("UnknownSetting", ["'gain_schedule', not a shared setting"]),
        ("FailsToBuild", ["could not be built: RuntimeError: no calibration file"]),
        ("NoUpdate", ["built a NoUpdate without update()"]),
        ("DescribesAnArray", ["describe() returned what JSON cannot hold", "ndarray"]),
        ("FAILING_TICK", ["is not a controller class or factory"]),
    ],
)
def test_a_plugin_with_the_wrong_interface_is_refused_before_the_trial(
    cli, monkeypatch, tmp_path: Path, attribute: str, fragments: list[str]
) -> None:
    install(monkeypatch, fake("wrong", attribute))
    result = cli("run", "-c", "wrong", "--out", tmp_path / "x.mcap")
    assert_one_clear_line(result, f"controller plug-in 'wrong' from {BROKEN}", *fragments)
    assert not (tmp_path / "x.mcap").exists()


def test_a_step_that_returns_no_command_is_named_too(cli, monkeypatch, tmp_path: Path) -> None:
    install(monkeypatch, fake("tuple", "ReturnsATuple"))
    out = tmp_path / "x.mcap"
    result = cli("run", "-c", "tuple", "-d", "1", "--out", out, "-q")
    assert_one_clear_line(
        result,
        "controller plug-in 'tuple'",
        "compute() returned a tuple, not a controllers.Command",
    )
    assert daq.load(out).attrs["outcome"]["exit_status"] == "fail"


def test_a_builtin_name_is_refused_and_the_builtin_runs(cli, monkeypatch, tmp_path: Path) -> None:
    install(monkeypatch, fake("svd-hanus", "FailsAtTick"))
    assert controller_names().count("svd-hanus") == 1
    out = tmp_path / "x.mcap"
    result = cli("run", "-c", "svd-hanus", "-d", "1", "--out", out, "-q")
    assert result.code == 0, result.err
    assert "the plug-in of that name from daq-broken-controller 9.9 is refused" in result.err
    assert "built-ins win" in result.err
    frame = daq.load(out)
    assert frame.attrs["trial"]["controller_package"]["name"] == "daq"
    assert frame.attrs["trial"]["controller"]["anti_windup"] == "hanus"  # the real svd-hanus
    listed = cli("controllers")
    assert listed.code == 1
    assert listed.err.splitlines() == [
        f"error: controller plug-in 'svd-hanus' from {BROKEN}: refused: a built-in "
        "controller has that name (built-ins win)"
    ]


def test_two_packages_with_one_name_are_refused(monkeypatch) -> None:
    other = FakeEntryPoint("twice", f"{HERE}:FailsAtTick")
    install(monkeypatch, other, FakeEntryPoint("twice", other.value, None))
    both = re.escape("'twice' from daq-broken-controller 9.9 and an unknown package")
    with pytest.raises(PluginError, match=f"{both}: more than one package provides it"):
        TrialSpec(controller="twice")


def test_a_name_that_cannot_be_a_file_name_is_refused(monkeypatch) -> None:
    install(monkeypatch, fake("../up", "FailsAtTick"))
    with pytest.raises(PluginError, match="may hold only letters, digits"):
        TrialSpec(controller="../up")


def test_discovery_imports_no_plugin(monkeypatch) -> None:
    loaded: list[str] = []

    class Counting(FakeEntryPoint):
        def load(self) -> object:
            loaded.append(self.name)
            return super().load()

    install(monkeypatch, Counting("counted", f"{HERE}:FailsAtTick"))
    assert "counted" in controller_names()
    TrialSpec(controller="svd-pi")
    assert loaded == []
    build_controller("counted", ControllerSettings())
    assert loaded == ["counted"]


def test_the_documented_example_is_the_test_plugin() -> None:
    docs = (REPO / "docs" / "plugins.md").read_text()
    plugin = REPO / "tests" / "plugins" / EXAMPLE_PLUGIN
    for source, language in (("pyproject.toml", "toml"), ("daq_example_controller.py", "python")):
        assert f"```{language}\n{(plugin / source).read_text()}```" in docs, source
    assert "(docs/plugins.md)" in (REPO / "README.md").read_text()
