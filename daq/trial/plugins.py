"""Controllers as the harness builds them, plug-ins included.

:func:`build_controller` builds a built-in as :func:`controllers.make_controller` does and
a plug-in inside a guard: whatever a plug-in does wrong — fails to import, is not a
controller factory, raises while it is built or in a tick, returns something that is not a
:class:`~controllers.Command` — becomes one :class:`~daq.core.errors.PluginError` naming the
plug-in and its package. The loop ends a trial on a harness error as on any other: the
actuators commanded off, the recording closed with exit status ``fail`` and that reason.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers import (
    CONTROLLERS,
    Command,
    Controller,
    ControllerEntry,
    ControllerPluginError,
    ControllerSettings,
    UnknownControllerError,
    controller_names,
    find_controller,
    shadowed_plugins,
)
from controllers.base import Vector
from daq.core.errors import ConfigError, PluginError

_METHODS = ("compute", "update", "reset", "describe")


def controller_entry(name: str) -> ControllerEntry:
    """The registry's entry for ``name``, its failures as the harness's errors."""
    try:
        return find_controller(name)
    except UnknownControllerError as exc:
        raise ConfigError(str(exc)) from None
    except ControllerPluginError as exc:
        raise PluginError(exc.name, exc.package, exc.problem) from None


def controller_package(name: str) -> dict[str, str]:
    """The package and version that provide the controller ``name`` (daq's for a built-in)."""
    entry = controller_entry(name)
    return {"name": entry.package, "version": entry.version}


@dataclass(frozen=True)
class Inventory:
    """Every controller there is: those that can be used, and the plug-ins that cannot."""

    usable: list[ControllerEntry] = field(default_factory=list)
    broken: list[PluginError] = field(default_factory=list)


def inventory() -> Inventory:
    """Load every plug-in and build every controller once on the default settings, so a
    plug-in that would fail in a trial's setup is found here; a plug-in that takes a
    built-in's name is refused."""
    found = Inventory()
    for name in controller_names():
        try:
            entry = controller_entry(name)
            build_controller(name, ControllerSettings())
        except PluginError as exc:
            found.broken.append(exc)
            continue
        found.usable.append(entry)
    for name in CONTROLLERS:
        for package in shadowed_plugins(name):
            refused = "refused: a built-in controller has that name (built-ins win)"
            found.broken.append(PluginError(name, package, refused))
    return found


def build_controller(name: str, settings: ControllerSettings) -> Controller:
    """The controller ``name`` built from ``settings``; a plug-in's comes guarded."""
    entry = controller_entry(name)
    if entry.builtin:
        return entry.factory(settings)
    package = f"{entry.package} {entry.version}"
    try:
        controller = entry.factory(settings)
    except Exception as exc:  # a plug-in's own failure, whatever its type
        raise PluginError(name, package, f"could not be built: {_said(exc)}") from exc
    missing = [m for m in _METHODS if not callable(getattr(controller, m, None))]
    if missing:
        raise PluginError(
            name, package, f"built a {type(controller).__name__} without {', '.join(missing)}()"
        )
    guarded = GuardedController(controller, name, package)
    guarded.describe()  # the recording needs it: a failure here is one before any file exists
    return guarded


class GuardedController:
    """A plug-in's controller whose every failure is a :class:`PluginError` naming it."""

    def __init__(self, inner: Controller, name: str, package: str) -> None:
        self.inner = inner
        self.name = name
        self.package = package

    def _failed(self, method: str, exc: Exception) -> PluginError:
        return PluginError(self.name, self.package, f"{method}() raised {_said(exc)}")

    def compute(self, reference: Vector, measurement: Vector) -> Command:
        try:
            command = self.inner.compute(reference, measurement)
        except Exception as exc:
            raise self._failed("compute", exc) from exc
        if not isinstance(command, Command):
            raise PluginError(
                self.name,
                self.package,
                f"compute() returned a {type(command).__name__}, not a controllers.Command",
            )
        unsaturated, proposed = _vector(command.unsaturated), _vector(command.proposed)
        if unsaturated is None or proposed is None:
            raise PluginError(
                self.name, self.package, "compute() returned a Command that is not two numbers"
            )
        if unsaturated is command.unsaturated and proposed is command.proposed:
            return command  # already float arrays: the usual case costs no copy
        return Command(unsaturated, proposed)

    def update(self, applied: Vector) -> None:
        try:
            self.inner.update(applied)
        except Exception as exc:
            raise self._failed("update", exc) from exc

    def reset(self) -> None:
        try:
            self.inner.reset()
        except Exception as exc:
            raise self._failed("reset", exc) from exc

    def describe(self) -> dict[str, Any]:
        try:
            described = self.inner.describe()
        except Exception as exc:
            raise self._failed("describe", exc) from exc
        if not isinstance(described, Mapping):
            raise PluginError(
                self.name,
                self.package,
                f"describe() returned a {type(described).__name__}, not a dict",
            )
        try:
            json.dumps(described)  # as the recording's metadata will hold it
        except (TypeError, ValueError) as exc:
            raise PluginError(
                self.name, self.package, f"describe() returned what JSON cannot hold: {exc}"
            ) from None
        return dict(described)


def _vector(values: Any) -> Vector | None:
    """``values`` as two floats, or None if they are not."""
    try:
        vector = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return vector if vector.shape == (2,) else None


def _said(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
