"""Schedule keys: what a schedule entry may hold, where each key sits in its text, and how
``daq schedule --keys`` lists them.

Keys are the settings table's (:mod:`daq.core.settings`): the
:class:`~daq.trial.spec.TrialSpec` fields, ``safety`` (a table of safety limits), the driver
options (:data:`DriverKeys`) and how to run the entry (:class:`RunKeys`).
"""

from __future__ import annotations

import difflib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgspec

from daq.core.errors import ConfigError
from daq.core.settings import Setting, schedule_settings, setting, settings_in


class RunKeys(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How a schedule runs an entry, as opposed to what the trial is: the settings table's
    ``run`` rows as a typed record (a test keeps the two the same)."""

    repeat: int = setting("repeat").default
    rest_until_within_deg: float | None = setting("rest_until_within_deg").default
    rest_timeout_s: float = setting("rest_timeout_s").default

    def check(self) -> None:
        """A :class:`~daq.core.errors.SettingError` for a value out of its range."""
        for row in settings_in("run"):
            row.check(getattr(self, row.name))


DriverKeys = msgspec.defstruct(
    "DriverKeys",
    [(row.name, row.kind, None) for row in settings_in("driver")],
    frozen=True,
    forbid_unknown_fields=True,
)
"""Driver options a schedule sets as keys of their own (they go into ``driver_options``, as
``daq run`` puts its options there): the table's driver rows, to check their types."""


@dataclass(frozen=True)
class Key:
    """One schedule key as ``daq schedule --keys`` lists it."""

    name: str
    type: str
    default: str
    meaning: str


def schedule_keys() -> list[Key]:
    """Every key a schedule entry may hold, from the settings table."""
    return [
        Key(row.key, _type_name(row.kind), _shown_default(row), row.help)
        for row in schedule_settings()
    ]


_TYPE_NAMES = {float: "number", int: "integer", str: "text", bool: "boolean"}


def _type_name(kind: Any) -> str:
    text = str(kind)
    for python, shown in _TYPE_NAMES.items():
        text = text.replace(f"<class '{python.__name__}'>", shown)
        text = re.sub(rf"\b{python.__name__}\b", shown, text)
    text = text.replace("typing.Any", "any").replace("None", "empty")
    text = re.sub(r"<class '(?:[\w.]*\.)?(\w+)'>", r"\1", text)
    if text.startswith("tuple[tuple[number, number, number], ..."):
        text = "rows of 3 numbers or empty"  # setpoints: (time, yaw, pitch) each
    elif text.startswith("tuple[tuple["):
        text = "2x2 numbers or empty" if "empty" in text else "2x2 numbers"
    elif text.startswith("tuple[number, number]"):
        text = "2 numbers or empty"
    return (
        text.replace("dict[text, any]", "table")
        .replace("list[text]", "list of text")
        .replace("SafetyLimits", "table")
        .replace(" | ", " or ")
    )


def keys_markdown() -> str:
    """The keys as the README's table shows them (a test keeps the two the same)."""
    lines = ["| key | type | default | meaning |", "|---|---|---|---|"]
    for key in schedule_keys():
        meaning = key.meaning.replace("|", "\\|")
        lines.append(f"| `{key.name}` | {key.type} | {key.default} | {meaning} |")
    return "\n".join(lines)


def _shown_default(row: Setting) -> str:
    value = row.default
    if row.key == "safety":
        return "(below)"
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, dict):
        return "{}"
    return json.dumps(value) if isinstance(value, str) else f"{value:g}"


def _known_keys() -> set[str]:
    return {row.key for row in schedule_settings() if row.place != "safety"}


def _check_known_keys(
    table: Any, where: str, line_of: Callable[[str], int | None], source: str
) -> None:
    """An unknown key, or safety limit, named with its line and the nearest valid key."""
    if not isinstance(table, dict):
        return
    checks: list[tuple[str, set[str], str]] = [("setting", _known_keys(), "")]
    safety = table.get("safety")
    if isinstance(safety, dict):
        limits = {row.name for row in settings_in("safety")}
        checks.append(("safety limit", limits, "safety"))
    for kind, known, inside in checks:
        keys = table.get(inside, {}) if inside else table
        for key in keys:
            if key in known:
                continue
            near = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.6)
            hint = f"; did you mean {near[0]!r}?" if near else "; daq schedule --keys lists them"
            line = line_of(key)
            at = f"line {line}: " if line is not None else ""
            raise ConfigError(f"{source}: {at}{where}: unknown {kind} {key!r}{hint}")


class _KeyLines:
    """Where keys sit in a schedule's text (tomllib keeps no positions): by section, the
    first line that assigns the key, in a table of its own or inline."""

    def __init__(self, text: str) -> None:
        self.lines = text.splitlines()
        self.sections: list[tuple[str | int, int]] = []
        trial = 0
        section: str | int = "top"
        for number, line in enumerate(self.lines, start=1):
            header = line.strip()
            if header.startswith("[[") and header.split("#")[0].strip() == "[[trial]]":
                trial += 1
                section = trial
            elif header.startswith("[") and not header.startswith("[["):
                name = header.strip("[] ").split(".")[0].strip()
                section = "defaults" if name == "defaults" else section if name == "trial" else name
            self.sections.append((section, number))

    def find(self, section: str | int, key: str) -> int | None:
        pattern = re.compile(rf"(?:^|[\s{{,.]){re.escape(key)}\s*=|[\"']{re.escape(key)}[\"']\s*=")
        for (where, number), line in zip(self.sections, self.lines, strict=True):
            if where == section and pattern.search(line.split("#")[0]):
                return number
        return None


LINK_ADDRESS_OPTIONS = frozenset({"port", "address", "name", "backend"})
"""Driver options that say where the limb is, not what the trial is: a resumed campaign may
find its limb on another port."""
