"""Schedule keys: what a schedule entry may hold, where each key sits in its text, and how
``daq schedule --keys`` lists them.

Keys are the :class:`~daq.trial.spec.TrialSpec` fields, ``safety`` (a table of safety limits),
the driver options of :class:`DriverKeys` and how to run the entry, :class:`RunKeys`.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import inspect
import itertools
import json
import re
import textwrap
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgspec

from daq.core.errors import ConfigError
from daq.core.safety import SafetyLimits
from daq.trial.spec import TrialSpec


class RunKeys(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How a schedule runs an entry, as opposed to what the trial is."""

    repeat: int = 1
    """Run the trial N times, each its own recording and manifest row, labelled -r1..-rN;
    repetition k runs with seed + k - 1."""
    rest_until_within_deg: float | None = None
    """Real limb: before the trial, wait with the coils off until both axes read within
    this many degrees of 0 (the pose every reference starts from)."""
    rest_timeout_s: float = 120.0
    """Real limb: the longest that wait lasts; then the trial starts anyway, with a warning."""


class DriverKeys(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Driver options a schedule sets as keys of their own (they go into ``driver_options``,
    as ``daq run`` puts its options there)."""

    faults: list[str] | str | None = None
    """sim: seeded faults, as daq run --fault: stall@T, drop=P, delay-spike=R, dead-coil=C@T."""
    plant: str | None = None
    """sim: a plant parameter file (JSON); the calibrated limb if unset."""
    plant_sample: int | None = None
    """sim: plausible limb N drawn from the plant's fitted uncertainty (0 = the fit)."""
    port: str | None = None
    """serial: the port, e.g. /dev/ttyACM0."""
    baudrate: int | None = None
    """serial: baud rate (115200)."""
    address: str | None = None
    """ble: the limb's address."""
    name: str | None = None
    """ble: the limb's advertised name."""


SPEC_MEANINGS = {
    "controller": "The control law: svd-hanus, svd-pi, diag-pi or open-loop.",
    "kp": "Proportional gain K_P.",
    "ki": "Integral gain K_I.",
    "pi_form": "standard: K_P(1 + K_I/s), the paper's; parallel: K_P + K_I/s, the lab's.",
    "discretisation": "python-control's c2d method for the controller.",
    "plant_axes": "lab: yaw follows u1+u2 (as the limb does); paper: eq. 2's rows.",
    "pairing": "diag-pi: the inputs driving yaw,pitch.",
    "reference": "step, figure8, circle, paper, or a CSV file time_s,yaw_deg,pitch_deg.",
    "amplitude_deg": "Step target (30), figure8/circle size (45), paper peak (90), degrees.",
    "period_s": "One loop of figure8/circle (20); the paper trajectory's length (60), s.",
    "step_on_s": "Step on time, s (6.2).",
    "step_off_s": "Step off time, s (16.8).",
    "step_window_start_s": "Start of the step error's hold window, s (on + 0.2).",
    "duration_s": "Trial length, s.",
    "rate_hz": "Loop rate, Hz.",
    "driver": "The limb: sim, replay, serial or ble.",
    "driver_options": "The driver's options as one table (or set them as keys of their own).",
    "seed": "Seed for the simulated limb's noise and faults.",
    "realtime": "Run the simulated limb on the wall clock instead of flat out.",
    "safety": "A table of safety limits (the safety.* keys).",
    "label": "A tag for the file name, the recording and the manifest.",
}
"""Meanings of the TrialSpec fields that carry no docstring of their own (a field's own
docstring, where it has one, is used instead)."""


@dataclass(frozen=True)
class Key:
    """One schedule key as ``daq schedule --keys`` lists it."""

    name: str
    type: str
    default: str
    meaning: str


def schedule_keys() -> list[Key]:
    """Every key a schedule entry may hold, from the structs that check them."""
    keys = []
    for struct, prefix in (
        (TrialSpec, ""),
        (SafetyLimits, "safety."),
        (DriverKeys, ""),
        (RunKeys, ""),
    ):
        docs = _field_docs(struct)
        fallback = SPEC_MEANINGS if struct is TrialSpec else {}
        for name, kind, default in _fields(struct):
            meaning = docs.get(name) or fallback.get(name, "")
            keys.append(Key(prefix + name, _type_name(kind), _shown_default(default), meaning))
    return keys


def _fields(cls: type) -> list[tuple[str, Any, Any]]:
    """(name, type, default) of a msgspec struct's or a dataclass's fields."""
    if dataclasses.is_dataclass(cls):
        hints = typing.get_type_hints(cls)
        return [(f.name, hints[f.name], f.default) for f in dataclasses.fields(cls)]
    found = []
    for info in msgspec.structs.fields(cls):
        default = (
            info.default_factory()
            if info.default_factory is not msgspec.NODEFAULT
            else info.default
        )
        found.append((info.name, info.type, default))
    return found


def _field_docs(cls: type) -> dict[str, str]:
    """A class's attribute docstrings (the string after each annotated field), one line each."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for node, after in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.replace("``", "").split())
    return docs


_TYPE_NAMES = {float: "number", int: "integer", str: "text", bool: "boolean"}


def _type_name(kind: Any) -> str:
    text = str(kind)
    for python, shown in _TYPE_NAMES.items():
        text = text.replace(f"<class '{python.__name__}'>", shown)
        text = re.sub(rf"\b{python.__name__}\b", shown, text)
    text = text.replace("typing.Any", "any").replace("None", "empty")
    text = re.sub(r"<class '(?:[\w.]*\.)?(\w+)'>", r"\1", text)
    if text.startswith("tuple[tuple["):
        text = "2x2 numbers or empty" if "empty" in text else "2x2 numbers"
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


def _shown_default(value: Any) -> str:
    if isinstance(value, SafetyLimits):
        return "(below)"
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, dict):
        return "{}"
    return json.dumps(value) if isinstance(value, str) else f"{value:g}"


def _known_keys() -> set[str]:
    return {
        info.name
        for struct in (TrialSpec, DriverKeys, RunKeys)
        for info in msgspec.structs.fields(struct)
    }


def _check_known_keys(
    table: Any, where: str, line_of: Callable[[str], int | None], source: str
) -> None:
    """An unknown key, or safety limit, named with its line and the nearest valid key."""
    if not isinstance(table, dict):
        return
    checks: list[tuple[str, set[str], str]] = [("setting", _known_keys(), "")]
    safety = table.get("safety")
    if isinstance(safety, dict):
        limits = {limit.name for limit in dataclasses.fields(SafetyLimits)}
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
