"""``daq run``: one trial, recorded to MCAP, then its summary."""

from __future__ import annotations

import inspect
import json
import logging
from collections.abc import Mapping
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.cli.choices import (
    ControllerName,
    Discretisation,
    DriverName,
    Pairing,
    PIForm,
    PlantAxes,
    PlantUnits,
)
from daq.cli.links import ble_driver_options
from daq.core.errors import ConfigError, SettingError
from daq.core.settings import SETTINGS, Setting, option_of

if TYPE_CHECKING:
    from daq.core.samples import Subscriber
    from daq.trial.runner import RunReport
    from daq.trial.spec import Matrix, TrialSpec

log = logging.getLogger(__name__)

CHOICES: dict[str, type[StrEnum]] = {
    "controllers": ControllerName,
    "pi_forms": PIForm,
    "discretisations": Discretisation,
    "plant_units": PlantUnits,
    "plant_axes": PlantAxes,
    "pairings": Pairing,
    "drivers": DriverName,
}
"""The enums that offer each registry's choices on the command line."""

RUN_SETTINGS = tuple(setting for setting in SETTINGS if setting.option is not None)
"""``daq run``'s options: the settings table's rows that have one."""


def _option(setting: Setting, choices: Mapping[str, type[StrEnum]]) -> inspect.Parameter:
    """One ``daq run`` option, as typer reads it from a parameter, made from its setting."""
    kind: Any = setting.cli_kind if setting.cli_kind is not None else setting.kind
    default = setting.default
    if setting.choices is not None:
        kind = choices[setting.choices]
        default = kind(default)
    # Always named: a flag is then just the flag (typer would add a --no- twin).
    option = typer.Option(
        setting.option,
        *([setting.short] if setting.short else []),
        help=setting.help,
        rich_help_panel=setting.panel,
        show_default=setting.shown_default if setting.shown_default is not None else True,
    )
    return inspect.Parameter(
        setting.parameter,
        inspect.Parameter.KEYWORD_ONLY,
        default=default,
        annotation=Annotated[kind, option],
    )


def given_on_command_line(ctx: typer.Context) -> set[str]:
    # By name: typer may carry its own copy of click's ParameterSource enum.
    explicit = {"COMMANDLINE", "ENVIRONMENT"}
    return {
        name
        for name in ctx.params
        if getattr(ctx.get_parameter_source(name), "name", None) in explicit
    }


def run(ctx: typer.Context, **options: Any) -> None:
    """Run one trial and record every tick to MCAP.

    Example: daq run --controller svd-hanus --traj figure8 --duration 60
    """
    values = {setting.key: _plain(options[setting.parameter]) for setting in RUN_SETTINGS}
    given = {key for key in values if key.replace(".", "_") in given_on_command_line(ctx)}
    if not values["foxglove"] and "foxglove_port" in given:
        raise ConfigError("--foxglove-port goes with --foxglove")
    try:
        spec = _spec_of(values)
        if spec.driver == "replay":
            spec = _replay_of(spec, values["recording"], given)
    except SettingError as exc:
        raise ConfigError(exc.worded(option_of)) from None
    report = run_and_print(
        spec,
        out=values["out"],
        overwrite=values["overwrite"],
        as_json=values["as_json"],
        quiet=values["quiet"],
        dry_run=values["dry_run"],
        foxglove_port=values["foxglove_port"] if values["foxglove"] else None,
        engine=values["engine"],
    )
    if report is not None:
        report.raise_for_outcome()


def options_signature(choices: Mapping[str, type[StrEnum]] = CHOICES) -> inspect.Signature:
    """``run``'s signature as typer reads it: the context, then an option per setting."""
    context = inspect.Parameter(
        "ctx", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=typer.Context
    )
    options = [_option(setting, choices) for setting in RUN_SETTINGS]
    return inspect.Signature([context, *options], return_annotation=None)


def _held_targets(
    traj: str, yaw: float | None, pitch: float | None, at: list[str] | None
) -> dict[str, Any]:
    """``hold_deg`` for ``-t hold``, ``setpoints`` for ``-t setpoints``; nothing otherwise."""
    from daq.core.references import parse_setpoint

    if traj == "hold":
        if at:
            raise ConfigError("--at goes with --traj setpoints; a hold takes --yaw and --pitch")
        return {"hold_deg": (yaw or 0.0, pitch or 0.0)}
    if yaw is not None or pitch is not None:
        raise ConfigError("--yaw and --pitch go with --traj hold")
    if traj == "setpoints":
        if not at:
            raise ConfigError(
                "--traj setpoints needs its setpoints: --at TIME:YAW,PITCH, repeatable"
            )
        return {"setpoints": tuple(parse_setpoint(text) for text in at)}
    if at:
        raise ConfigError("--at goes with --traj setpoints")
    return {}


run.__signature__ = options_signature()  # type: ignore[attr-defined]


def _plain(value: Any) -> Any:
    """A choice as its text; everything else as typed."""
    return value.value if isinstance(value, StrEnum) else value


def _spec_of(values: dict[str, Any]) -> TrialSpec:
    """The trial spec the options describe: each setting to its place in the spec."""
    from daq.core.safety import SafetyLimits
    from daq.trial.spec import TrialSpec

    driver = values["driver"]
    plant: Path | None = values["plant"]
    if plant is not None and driver == "sim":
        _check_plant(plant, values["plant_units"], values["plant_matrix_deg"])
    fields = {s.key: values[s.key] for s in RUN_SETTINGS if s.place == "spec"}
    fields["setpoints"] = None
    fields |= _held_targets(
        values["reference"], values["yaw"], values["pitch"], values["setpoints"]
    )
    fields["plant_matrix_deg"] = _plant_matrix(
        values["plant_units"], values["plant_matrix_deg"], driver, plant
    )
    options = {s.name: _option_value(values[s.key]) for s in RUN_SETTINGS if s.place == "driver"}
    safety = {s.name: values[s.key] for s in RUN_SETTINGS if s.place == "safety"}
    return TrialSpec(
        **fields,
        driver_options=options | ble_driver_options(driver),  # DAQ_BLE_BACKEND, at the edge
        safety=SafetyLimits(**safety),
    )


def _option_value(value: Any) -> Any:
    """A driver option as a spec keeps it: paths as text, repeated options as a list."""
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, list | tuple):
        return list(value) or None
    return value


def _check_plant(plant: Path, units: str, matrix_given: str | None) -> None:
    """A plant file whose limb barely bends is the file's fault, said as such (not as the
    controller's, which then cannot invert the gain matrix derived from it)."""
    from daq.sim.model import calibrated_matrix
    from daq.trial.spec import check_plant_bends, identified_plant_matrix

    if units in ("default", "calibrated"):
        matrix = calibrated_matrix(plant)  # cached: the spec resolves the same one
    elif units == "identified" and matrix_given is None:
        matrix = identified_plant_matrix(plant)
    else:
        return
    check_plant_bends(plant, matrix, name="--plant")


def _plant_matrix(units: str, text: str | None, driver: str, plant: Path | None) -> Matrix | None:
    """The identified gain matrix: given as text, or identified from the simulated limb."""
    from daq.trial.spec import identified_plant_matrix, parse_plant_matrix

    if units != "identified":
        if text is not None:
            raise ConfigError("--plant-matrix goes with --plant-units identified")
        return None
    if text is not None:
        return parse_plant_matrix(text)
    if driver != "sim":
        raise ConfigError(
            "--plant-units identified on a real limb needs --plant-matrix "
            "(e.g. from daq model show on a plant fitted to its logs)"
        )
    return identified_plant_matrix(plant)


def _replay_of(spec: TrialSpec, recording: Path | None, given: set[str]) -> TrialSpec:
    """The recording's own spec, with only the settings given on the command line changed."""
    from daq.trial.replay import replay_spec

    if recording is None:
        raise ConfigError("--driver replay needs the recording to replay: --from REC.mcap")
    cannot = [s.option for s in RUN_SETTINGS if s.key in given and not s.replayable]
    if cannot:
        raise ConfigError(
            "a replay follows the recording's reference and limb, so it cannot take "
            + ", ".join(str(option) for option in cannot)
        )
    changed = [s for s in RUN_SETTINGS if s.key in given and s.place in ("spec", "safety")]
    changes = {s.key: getattr(spec, s.key) for s in changed if s.place == "spec"}
    safety = {s.name: getattr(spec.safety, s.name) for s in changed if s.place == "safety"}
    return replay_spec(recording, changes, safety=safety)


def run_and_print(
    spec: TrialSpec,
    *,
    out: Path | None,
    overwrite: bool = False,
    as_json: bool = False,
    quiet: bool = False,
    dry_run: bool = False,
    foxglove_port: int | None = None,
    engine: str = "auto",
) -> RunReport | None:
    """Run a spec as ``daq run`` does and print its summary (the spec itself for a dry
    run, which returns None). ``foxglove_port``: also serve the trial live to Foxglove
    there. ``engine``: what runs it (:func:`daq.trial.engine.choose_engine`), said in the
    dry run's and ``--json``'s output. The caller decides what an unfinished trial means."""
    from daq.cli.console import stdout
    from daq.trial import runner
    from daq.trial.engine import choose_engine

    try:
        path = runner.prepare(spec, out, overwrite=overwrite)
    except SettingError as exc:  # the reference's settings, checked as it is built
        raise ConfigError(exc.worded(option_of)) from None
    live = foxglove_port is not None  # the Foxglove server must see each tick as it comes
    chosen = choose_engine(spec, engine, live=live)
    if dry_run:
        for message in runner.spec_warnings(spec):
            log.warning(message)
        stdout.print_json(json.dumps(_as_run(spec) | {"engine": chosen}))
        return None
    # Only a trial that runs needs these (the report reads its recording back).
    from daq.analysis.report import jsonable
    from daq.cli.console import ProgressDisplay, summary_lines

    subscribers: list[Subscriber] = [] if quiet or as_json else [ProgressDisplay()]
    server = None
    if foxglove_port is not None:
        from daq.cli.foxglove_live import FoxgloveLive

        server = FoxgloveLive(foxglove_port)  # before the trial: a taken port is an error now
        log.info("Foxglove: open a Foxglove WebSocket connection to %s", server.url)
        subscribers.append(server)
    try:
        report = runner.execute(
            spec, path, overwrite=overwrite, subscribers=subscribers, engine=engine
        )
    finally:
        if server is not None:
            server.close()  # also if the trial never started (a limb that did not answer)
    if report.row:
        if as_json:
            print(json.dumps(jsonable(report.row | {"engine": report.result.engine})))
        else:
            print("\n".join(summary_lines(report.row)))
    return report


def _as_run(spec: TrialSpec) -> dict[str, Any]:
    """The spec as it will run: the reference's settings left unset show the values it
    takes for them (a figure eight's 45 deg and 20 s); None where one does not apply. A
    replay's are the recording's, as recorded."""
    settings = spec.to_dict()
    if spec.driver == "replay":
        return settings
    return settings | spec.reference_settings()
