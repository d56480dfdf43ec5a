"""One error tree, typed choices, strict specs."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from enum import StrEnum
from typing import Any

import pytest

import daq.cli
import daq.core.errors
from controllers import DISCRETISATIONS, PI_FORMS, controller_names
from controllers.plant import AXES
from daq.analysis.report import FORMATS
from daq.cli import choices
from daq.core.errors import ConfigError, DaqError, InterruptedByUserError
from daq.drivers import DRIVERS
from daq.trial.spec import PAIRINGS, PLANT_UNITS, TrialSpec


def daq_errors() -> list[type[DaqError]]:
    return [
        value
        for value in vars(daq.core.errors).values()
        if inspect.isclass(value) and issubclass(value, DaqError)
    ]


def test_the_error_tree_is_drawn_in_the_module_docstring_with_exit_codes() -> None:
    doc = daq.core.errors.__doc__ or ""
    for error in daq_errors():
        match = re.search(rf"{error.__name__} \((\d+)\)", doc)
        assert match, f"{error.__name__} is not drawn in daq.core.errors' docstring"
        assert int(match.group(1)) == error.exit_code, error
        assert error.__doc__, f"{error.__name__} has no docstring"


def test_interrupts_exit_as_shells_expect() -> None:
    assert InterruptedByUserError("Ctrl-C", "x").exit_code == 130
    assert InterruptedByUserError("SIGTERM", "x").exit_code == 143


def test_no_error_classes_live_outside_the_error_module() -> None:
    product = [daq.cli.__name__] + [
        f"daq.cli.{info.name}" for info in pkgutil.iter_modules(daq.cli.__path__)
    ]
    for name in [
        *product,
        "daq.trial.runner",
        "daq.campaign.schedule",
        "daq.trial.spec",
        "daq.analysis.report",
    ]:
        module = importlib.import_module(name)
        for value in vars(module).values():
            if inspect.isclass(value) and issubclass(value, DaqError):
                assert value.__module__ == "daq.core.errors", f"{value.__name__} defined in {name}"


@pytest.mark.parametrize(
    ("enum", "registry"),
    [
        (choices.ControllerName, controller_names()),
        (choices.PIForm, PI_FORMS),
        (choices.Discretisation, DISCRETISATIONS),
        (choices.PlantUnits, PLANT_UNITS),
        (choices.PlantAxes, AXES),
        (choices.Pairing, tuple(PAIRINGS)),
        (choices.DriverName, tuple(DRIVERS)),
        (choices.ReportFormat, FORMATS),
    ],
)
def test_the_cli_choices_are_the_registries(enum: type[StrEnum], registry: tuple[str, ...]) -> None:
    assert tuple(member.value for member in enum) == tuple(registry)


def test_spec_from_a_mapping_is_strict_and_speaks_the_files_terms() -> None:
    assert TrialSpec.from_mapping({"kp": 1, "duration_s": 2}).kp == 1.0
    cases: dict[str, dict[str, Any]] = {
        "unknown setting 'kpp'": {"kpp": 1.0},
        "kp must be a number, got 'fast'": {"kp": "fast"},
        "realtime must be true or false, got 'yes'": {"realtime": "yes"},
        "seed must be a whole number, got 1.5": {"seed": 1.5},
        "duration_s must be a number, got True": {"duration_s": True},
        "driver_options must be a table": {"driver_options": [1]},
        "unknown safety limit 'max_duty'": {"safety": {"max_duty": 0.5}},
        "safety.input_limit must be a number, got 'x'": {"safety": {"input_limit": "x"}},
        "plant_matrix_deg must be 2x2": {"plant_units": "identified", "plant_matrix_deg": [[1]]},
        "label must be text": {"label": 3},
    }
    for message, data in cases.items():
        with pytest.raises(ConfigError, match=re.escape(f"plan.toml: {message}")):
            TrialSpec.from_mapping(data, where="plan.toml")


def test_a_spec_round_trips_through_its_dict() -> None:
    spec = TrialSpec(
        plant_units="identified",
        plant_matrix_deg=((1.0, 2.0), (3.0, -4.0)),
        driver_options={"faults": ["drop=0.1"]},
        label="x",
    )
    assert TrialSpec.from_mapping(spec.to_dict()) == spec
    assert spec.with_changes(kp=1.0).kp == 1.0
    with pytest.raises(ConfigError, match="kp must be a number from 0 to 1000"):
        spec.with_changes(kp=-1.0)
