"""``daq controllers``: every controller, built-in and plug-in, with its settings and package."""

from __future__ import annotations

import json
import sys
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    from controllers import ControllerEntry


def controllers(
    as_json: Annotated[bool, typer.Option("--json", help="Print the list as JSON.")] = False,
) -> None:
    """List every controller -c/--controller takes: the settings it reads with their
    defaults, and the package (and version) that provides it.

    Plug-ins are packages that declare an entry point in the group daq.controllers
    (docs/plugins.md). One that cannot be used (it fails to import, is not a controller,
    fails to build, or takes a built-in's name) is named on stderr, with its package and
    the reason, and the command then exits 1.
    """
    from daq.trial.plugins import inventory

    found = inventory()
    if as_json:
        rows: list[dict[str, Any]] = [_row(entry) for entry in found.usable]
        rows += [
            {"name": error.name, "package": error.package, "problem": error.problem}
            for error in found.broken
        ]
        print(json.dumps(rows, indent=2))
    else:
        print("\n".join(_table(found.usable)))
    for error in found.broken:
        print(f"error: {error}", file=sys.stderr)
    if found.broken:
        raise typer.Exit(1)


def _settings(entry: ControllerEntry) -> list[dict[str, Any]]:
    """The settings ``entry`` reads as a trial spec names them, with the option and default."""
    from daq.core.settings import CONTROLLER_SETTING_KEYS, option_of
    from daq.trial.spec import TrialSpec

    return [
        {
            "setting": setting,
            "key": key,
            "option": option_of(key),
            "default": TrialSpec.default_of(key),
        }
        for setting in entry.settings_used
        for key in CONTROLLER_SETTING_KEYS[setting]
    ]


def _row(entry: ControllerEntry) -> dict[str, Any]:
    return {
        "name": entry.name,
        "builtin": entry.builtin,
        "package": entry.package,
        "version": entry.version,
        "summary": entry.summary,
        "settings": _settings(entry),
    }


def _table(entries: list[ControllerEntry]) -> list[str]:
    width = max(len(entry.name) for entry in entries)
    lines = []
    for entry in entries:
        kind = "built-in" if entry.builtin else "plug-in"
        lines.append(f"{entry.name:<{width}}  {entry.package} {entry.version} ({kind})")
        indent = " " * (width + 2)
        if entry.summary:
            lines.append(indent + entry.summary)
        lines += _wrapped(
            [f"{s['option']} {_shown(s['default'])}" for s in _settings(entry)] or ["(none)"],
            indent,
        )
    return lines


def _wrapped(items: list[str], indent: str, width: int = 96) -> list[str]:
    """``items`` two spaces apart, in lines of at most ``width``, never split inside one."""
    lines = [indent]
    for item in items:
        if lines[-1].strip() and len(lines[-1]) + 2 + len(item) > width:
            lines.append(indent)
        lines[-1] += ("  " if lines[-1].strip() else "") + item
    return lines


def _shown(value: Any) -> str:
    if value is None:
        return "none"
    return f"{value:g}" if isinstance(value, float) else str(value)
