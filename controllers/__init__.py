"""Control laws for a two-input, two-output SMA limb.

This package knows nothing of drivers, files or clocks: a controller maps (reference,
measurement) to a command and is told what was applied. Pick one by name::

    from controllers import ControllerSettings, make_controller
    ctrl = make_controller("svd-hanus", ControllerSettings(kp=2.0, ki=1.5, rate_hz=100))

Names resolve to the built-ins first, then to plug-ins: any installed package may add a
controller through the entry-point group ``daq.controllers`` (:data:`ENTRY_POINT_GROUP`),
whose value names a :class:`~controllers.base.ControllerFactory` (docs/plugins.md). A
plug-in is found by reading the installed packages' metadata and imported only when its
controller is asked for, so a broken one affects nothing else; it then fails with a
:class:`ControllerPluginError` naming it and its package. A plug-in cannot replace a
built-in: the built-in of that name always wins.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from controllers.base import (
    DISCRETISATIONS,
    PI_FORMS,
    SETTING_NAMES,
    Command,
    Controller,
    ControllerFactory,
    ControllerSettings,
    Discretisation,
    PIForm,
)
from controllers.linear import DiscretePI, diagonal_pi, svd_pi
from controllers.open_loop import OpenLoop
from controllers.plant import AXES, UNITS, BeamGeometry, PlantModel
from controllers.saturation import clip, preserve_direction

Factory = Callable[[ControllerSettings], Controller]

CONTROLLERS: dict[str, Factory] = {
    "svd-hanus": lambda s: svd_pi(s, anti_windup=True),
    "svd-pi": lambda s: svd_pi(s, anti_windup=False),
    "diag-pi": diagonal_pi,
    "open-loop": OpenLoop,
}
"""The built-in controllers by the name the CLI and the recordings use."""

_PI_SETTINGS = ("kp", "ki", "pi_form", "rate_hz", "discretisation", "plant", "input_limit")
BUILTIN_SETTINGS: dict[str, tuple[str, ...]] = {
    "svd-hanus": _PI_SETTINGS,
    "svd-pi": _PI_SETTINGS,
    "diag-pi": (*_PI_SETTINGS, "pairing"),
    "open-loop": ("plant", "input_limit"),
}
"""The shared settings each built-in reads (a plug-in declares its own ``settings_used``)."""

BUILTIN_SUMMARIES: dict[str, str] = {
    "svd-hanus": "The paper's: SVD-decoupled PI, Hanus anti-windup, N(u) saturation.",
    "svd-pi": "SVD-decoupled PI without anti-windup.",
    "diag-pi": "One PI per output, each paired with one input; no decoupling.",
    "open-loop": "u = N(G^-1 r): no feedback; the baseline.",
}

ENTRY_POINT_GROUP = "daq.controllers"
"""The entry-point group a package declares its controllers in."""

PLUGIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
"""What a plug-in's name may look like: it becomes part of a recording's file name."""

BUILTIN_PACKAGE = "daq"
"""The distribution that ships this package, and so the built-ins."""


class PluginPackage(Protocol):
    """The distribution an entry point comes from (``importlib.metadata.Distribution``)."""

    @property
    def name(self) -> str: ...

    @property
    def version(self) -> str: ...


class PluginEntryPoint(Protocol):
    """What the registry reads of an entry point (``importlib.metadata.EntryPoint``)."""

    @property
    def name(self) -> str: ...

    @property
    def value(self) -> str: ...

    @property
    def dist(self) -> PluginPackage | None: ...

    def load(self) -> Any: ...


@functools.cache
def _installed_entry_points() -> tuple[PluginEntryPoint, ...]:
    from importlib.metadata import entry_points

    return tuple(entry_points(group=ENTRY_POINT_GROUP))


def plugin_entry_points() -> tuple[PluginEntryPoint, ...]:
    """Every installed package's ``daq.controllers`` entry points, read from their metadata
    once per process (nothing is imported)."""
    return _installed_entry_points()


def package_of(entry_point: PluginEntryPoint) -> str:
    """``name version`` of the package that declares ``entry_point``."""
    dist = entry_point.dist
    return f"{dist.name} {dist.version}" if dist is not None else "an unknown package"


@dataclass(frozen=True)
class ControllerEntry:
    """One controller the registry knows: what builds it, the shared settings it reads,
    and the package (distribution) and version that provide it."""

    name: str
    factory: Factory
    settings_used: tuple[str, ...]
    package: str
    version: str
    summary: str = ""

    @property
    def builtin(self) -> bool:
        return self.name in CONTROLLERS

    def defaults(self) -> dict[str, Any]:
        """Each setting it reads, with its default."""
        settings = ControllerSettings()
        return {name: getattr(settings, name) for name in self.settings_used}


class UnknownControllerError(KeyError):
    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name

    def __str__(self) -> str:
        return f"unknown controller {self.name!r}; choose one of: {', '.join(controller_names())}"


class ControllerPluginError(Exception):
    """A plug-in that cannot be used: it fails to import, is not a controller factory, or
    its controller fails. Names the plug-in and the package that provides it."""

    def __init__(self, name: str, package: str, problem: str) -> None:
        super().__init__(f"controller plug-in {name!r} from {package}: {problem}")
        self.name = name
        self.package = package
        self.problem = problem


def controller_names() -> tuple[str, ...]:
    """The built-ins, then every other name a plug-in declares, sorted: what ``daq run
    --controller`` offers (a broken plug-in is offered too, and fails clearly when used)."""
    plugins = {ep.name for ep in plugin_entry_points()} - set(CONTROLLERS)
    return (*CONTROLLERS, *sorted(plugins))


def shadowed_plugins(name: str) -> list[str]:
    """The packages whose plug-in is refused because a built-in is called ``name``."""
    if name not in CONTROLLERS:
        return []
    return [package_of(ep) for ep in plugin_entry_points() if ep.name == name]


def find_controller(name: str) -> ControllerEntry:
    """The built-in called ``name``, else the plug-in, loaded and checked.

    Raises :class:`UnknownControllerError` for a name nobody provides and
    :class:`ControllerPluginError` for a plug-in that cannot be used.
    """
    if name in CONTROLLERS:
        return ControllerEntry(
            name,
            CONTROLLERS[name],
            BUILTIN_SETTINGS[name],
            BUILTIN_PACKAGE,
            _builtin_version(),
            BUILTIN_SUMMARIES[name],
        )
    found = [ep for ep in plugin_entry_points() if ep.name == name]
    if not found:
        raise UnknownControllerError(name)
    if len(found) > 1:
        packages = " and ".join(package_of(ep) for ep in found)
        raise ControllerPluginError(
            name, packages, "more than one package provides it; uninstall all but one"
        )
    return load_plugin(found[0])


def load_plugin(entry_point: PluginEntryPoint) -> ControllerEntry:
    """Import a plug-in and check that it is a controller factory."""
    name, package = entry_point.name, package_of(entry_point)

    def broken(problem: str) -> ControllerPluginError:
        return ControllerPluginError(name, package, problem)

    if not PLUGIN_NAME.fullmatch(name):
        raise broken("a name may hold only letters, digits, '.', '_' and '-'")
    try:
        factory = entry_point.load()
    except Exception as exc:  # whatever the plug-in's import raises is its failure
        raise broken(
            f"{entry_point.value!r} failed to import: {type(exc).__name__}: {exc}"
        ) from exc
    if not callable(factory):
        raise broken(f"{entry_point.value!r} is not a controller class or factory")
    used = getattr(factory, "settings_used", None)
    if not isinstance(used, tuple | list) or not all(isinstance(s, str) for s in used):
        raise broken(
            f"{entry_point.value!r} does not declare settings_used, the tuple of "
            f"settings it reads (from: {', '.join(SETTING_NAMES)})"
        )
    unknown = [s for s in used if s not in SETTING_NAMES]
    if unknown:
        raise broken(
            f"settings_used names {', '.join(map(repr, unknown))}, not a shared setting "
            f"(choose from: {', '.join(SETTING_NAMES)})"
        )
    dist = entry_point.dist
    doc = (getattr(factory, "__doc__", None) or "").strip()
    return ControllerEntry(
        name,
        factory,
        tuple(used),
        dist.name if dist is not None else "unknown",
        dist.version if dist is not None else "unknown",
        doc.splitlines()[0] if doc else "",
    )


@functools.cache
def _builtin_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(BUILTIN_PACKAGE)
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown"


def make_controller(name: str, settings: ControllerSettings | None = None) -> Controller:
    """Build the controller called ``name`` (a built-in or a plug-in)."""
    return find_controller(name).factory(settings or ControllerSettings())


__all__ = [
    "AXES",
    "BUILTIN_SETTINGS",
    "CONTROLLERS",
    "DISCRETISATIONS",
    "ENTRY_POINT_GROUP",
    "PI_FORMS",
    "PLUGIN_NAME",
    "SETTING_NAMES",
    "UNITS",
    "BeamGeometry",
    "Command",
    "Controller",
    "ControllerEntry",
    "ControllerFactory",
    "ControllerPluginError",
    "ControllerSettings",
    "DiscretePI",
    "Discretisation",
    "OpenLoop",
    "PIForm",
    "PlantModel",
    "PluginEntryPoint",
    "PluginPackage",
    "UnknownControllerError",
    "clip",
    "controller_names",
    "find_controller",
    "load_plugin",
    "make_controller",
    "package_of",
    "plugin_entry_points",
    "preserve_direction",
    "shadowed_plugins",
]
