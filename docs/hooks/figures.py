"""MkDocs hook: every figure a page shows comes from the code or from a result file.

A page never types a parameter, a default or a measured figure: it names it, and the build
puts the value in. ``{{ NAME ARG ... }}`` on a page is replaced by:

* ``{{ plant bend.offset_relax_per_s [FORMAT] }}``: a parameter of the shipped limb
  (``daq/sim/default_plant.json``, read by ``LimbParams``); ``{{ plant_table }}`` all of
  them, with units and reasons, as ``daq model show`` lists them;
* ``{{ default run --kp [FORMAT] }}``: the default of a command's option, from the click
  command the ``daq`` CLI runs (``{{ default model fit --out }}`` for a group's command);
* ``{{ code daq.core.references.Step.on_s [FORMAT] }}``: a constant or a default of the code
  (``daq.cli.console.ProgressDisplay(line_every_s)``: a parameter's default);
* ``{{ cli_reference }}``: every command and option, from the CLI by typer's own docs
  generator;
* ``{{ api daq.core }}``: the API reference of a package's public face (``__all__``);
* ``{{ schedule_keys }}``: the table of schedule keys, as ``daq schedule --keys`` lists them;
* ``{{ result PATTERN KEY [FORMAT] }}``: a figure of the newest result file
  ``benchmarks/results/PATTERN`` (``figures.samples_lost``, ``rows[3].latency_p99_ms``);
  ``{{ result_file PATTERN }}`` a link to that file; ``{{ ble_table }}`` the BLE
  benchmark's table;
* ``{{ figure PATH KEY [FORMAT] }}``: a figure of a result file kept with the docs
  (``docs/PATH``), ``{{ ranking PATH }}`` the ranking table such a file holds.

A name the hook does not know, or a figure that is not there, fails the build: a page
cannot show a figure that nothing produced. The hook also adds the READMEs kept beside the
code (benchmarks, firmware, golden recordings) and the benchmarks' result files to the site.
"""

from __future__ import annotations

import fnmatch
import functools
import json
import posixpath
import re
import shlex
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # mkdocs itself only when the site is built: the tests import this file
    from mkdocs.config.defaults import MkDocsConfig
    from mkdocs.structure.files import Files
    from mkdocs.structure.pages import Page


class FigureError(Exception):
    """A figure that cannot be shown; the build turns it into mkdocs' own error."""


ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "benchmarks" / "results"
BESIDE_THE_CODE = ("benchmarks/README.md", "firmware/README.md", "data/README.md")
"""READMEs that live beside what they describe and are pages of the site too."""

DIRECTIVE = re.compile(r"\{\{(?P<literal>!?)\s*(?P<name>\w+)(?P<args>[^}]*)\}\}")
"""``{{ name args }}``; ``{{! name args }}`` is shown as it is, without the ``!``."""
KEY_PART = re.compile(r"(?P<key>[^.\[\]]+)|\[(?P<index>\d+)\]|\[(?P<where>[^\]]*=[^\]]*)\]")
"""``a.b[2].c``, or ``groups[controller=svd-pi,reference^=paper]``: the one list item whose
fields are (``=``) or start with (``^=``) those values."""


def _fmt(value: Any, spec: str = ".4g") -> str:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return str(value)
    return format(value, spec)


@functools.cache
def _shipped_limb() -> Any:
    from daq.sim.params import DEFAULT_PLANT_FILE, LimbParams

    return LimbParams.load(DEFAULT_PLANT_FILE)


def plant(name: str, spec: str = ".4g") -> str:
    """One parameter of the shipped limb, by its dotted name (``daq model show``'s)."""
    group, _, field = name.partition(".")
    value = getattr(getattr(_shipped_limb(), group, None), field, None)
    if value is None or not field:
        raise FigureError(f"the shipped limb has no parameter {name!r}")
    if isinstance(value, tuple):
        return ", ".join(_fmt(v, spec) for v in value)
    return _fmt(value, spec)


def plant_table() -> str:
    rows = _shipped_limb().describe()
    lines = ["| parameter | value | unit | why |", "|---|---:|---|---|"]
    lines += [f"| `{name}` | {value} | {unit} | {why} |" for name, value, unit, why in rows]
    return "\n".join(lines)


def schedule_keys() -> str:
    from daq.campaign.keys import keys_markdown

    return keys_markdown()


@functools.cache
def cli_command() -> Any:
    import typer

    from daq.cli import app

    return typer.main.get_command(app)


def cli_reference() -> str:
    """Every command with its options, by typer's own docs generator (``typer … utils docs``),
    one heading level down so that the page keeps its title."""
    import typer
    from typer.cli import get_docs_for_click

    command = cli_command()
    with typer.Context(command, info_name="daq") as context:
        docs = get_docs_for_click(obj=command, ctx=context, name="daq")
    return re.sub(r"^#", "##", docs, flags=re.M).strip()


API_PACKAGES = (
    "daq",
    "daq.core",
    "daq.link",
    "daq.recording",
    "daq.sim",
    "daq.analysis",
    "daq.emulator",
    "daq.drivers",
    "daq.trial",
    "daq.model",
    "daq.campaign",
    "controllers",
)
"""The packages with a page in the API reference (``docs/reference/api/``)."""


def _owner(module: str) -> str:
    """The package whose API page documents what ``module`` defines: the deepest one."""
    owners = [p for p in API_PACKAGES if module == p or module.startswith(f"{p}.")]
    return max(owners, key=len, default="")


def api(package: str) -> str:
    """mkdocstrings blocks for a package's public face (its ``__all__``): the package's
    docstring, then each name where it is defined, so the reference follows the code."""
    import importlib
    import inspect

    module = importlib.import_module(package)
    names = getattr(module, "__all__", None)
    if not names:
        raise FigureError(f"{package} has no __all__: its public face is not declared")
    blocks = [f"::: {package}\n    options:\n      members: false\n      show_root_heading: false"]
    elsewhere = []
    options = "\n    options:\n      heading_level: 2"
    for name in names:
        thing = getattr(module, name)
        defined = getattr(thing, "__module__", None) or package
        if not (inspect.isclass(thing) or inspect.isfunction(thing)):
            blocks.append(f"::: {package}.{name}{options}")
        elif _owner(defined) == package:
            blocks.append(
                f"::: {defined}.{thing.__qualname__}\n    options:\n      heading_level: 2"
            )
        else:  # re-exported from a lower package, and documented there
            elsewhere.append(f"[`{name}`][{defined}.{thing.__qualname__}]")
    if elsewhere:
        blocks.append("Also here, from the packages below: " + ", ".join(elsewhere) + ".")
    return "\n\n".join(blocks)


def default(*words: str) -> str:
    """The default of an option: ``run --kp``, ``model fit --out``, then a format if any."""
    at = next((i for i, word in enumerate(words) if word.startswith("-")), None)
    if at is None or len(words) > at + 2:
        raise FigureError(f"default needs a command, an option and at most a format: {words}")
    path, option, spec = words[:at], words[at], (words[at + 1 :] or (".4g",))[0]
    command = cli_command()
    for word in path:
        command = getattr(command, "commands", {}).get(word)
        if command is None:
            raise FigureError(f"daq has no command {' '.join(path)!r}")
    for param in command.params:
        if option in param.opts:
            value = param.default() if callable(param.default) else param.default
            if value is None:
                raise FigureError(f"daq {' '.join(path)} {option} has no default")
            return _fmt(getattr(value, "value", value), spec)
    raise FigureError(f"daq {' '.join(path)} has no option {option}")


def code(dotted: str, spec: str = ".4g") -> str:
    """A constant or a default of the code by its dotted name: ``daq.core.references.Step.on_s``,
    or a callable's parameter default: ``daq.cli.console.ProgressDisplay(line_every_s)``."""
    import importlib
    import inspect

    dotted, _, parameter = dotted.removesuffix(")").partition("(")
    path, _, items = dotted.partition("[")
    parts = path.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            value: Any = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            if not hasattr(value, name):
                raise FigureError(f"the code has no {dotted!r}")
            value = getattr(value, name)
        if items:  # PAPER_TABLE1[kp=0.5,duration_s=60.0].yaw_deg: an item, then its fields
            value = lookup({"_": value}, "_[" + items, attributes=True)
        if parameter:
            found = inspect.signature(value).parameters.get(parameter)
            if found is None or found.default is inspect.Parameter.empty:
                raise FigureError(f"{dotted} has no parameter {parameter!r} with a default")
            value = found.default
        return _fmt(getattr(value, "value", value), spec)
    raise FigureError(f"the code has no module for {dotted!r}")


def newest_result(pattern: str) -> Path:
    found = sorted(p for p in RESULTS.glob("*.json") if fnmatch.fnmatch(p.name, pattern))
    if not found:
        raise FigureError(f"no result file benchmarks/results/{pattern}")
    return found[-1]  # names end in the run's date and time: the last is the newest


def _matches(item: Any, where: str) -> bool:
    for condition in where.split(","):
        name, op, wanted = re.split(r"(\^?=)", condition, maxsplit=1)
        field = name.strip()
        value = str(item.get(field) if isinstance(item, dict) else getattr(item, field, None))
        if not (value.startswith(wanted) if op == "^=" else value == wanted):
            return False
    return True


def lookup(record: Any, key: str, *, attributes: bool = False) -> Any:
    """The figure ``key`` names in ``record``; with ``attributes``, names may be attributes."""
    value = record
    for part in KEY_PART.finditer(key):
        if attributes and part["key"] and not isinstance(value, dict):
            if not hasattr(value, part["key"]):
                raise FigureError(f"no {part['key']!r} in {key!r}")
            value = getattr(value, part["key"])
            continue
        try:
            if part["where"]:
                found = [item for item in value if _matches(item, part["where"])]
                if len(found) != 1:
                    raise FigureError(f"{len(found)} items match [{part['where']}] in {key!r}")
                value = found[0]
            else:
                value = value[int(part["index"])] if part["index"] else value[part["key"]]
        except (KeyError, IndexError, TypeError):
            raise FigureError(f"no figure {key!r} in the result file") from None
    return value


def result(pattern: str, key: str, spec: str = ".4g") -> str:
    path = newest_result(pattern)
    value = lookup(json.loads(path.read_text(encoding="utf-8")), key)
    if isinstance(value, dict | list):
        raise FigureError(f"{path.name}: {key!r} is not one figure")
    return _fmt(value, spec)


def figure(path: str, key: str, spec: str = ".4g") -> str:
    """A figure of a result file kept with the docs (``compare/controllers.json``)."""
    value = lookup(_docs_json(path), key)
    if isinstance(value, dict | list):
        raise FigureError(f"{path}: {key!r} is not one figure")
    return _fmt(value, spec)


def _docs_json(path: str) -> Any:
    try:
        return json.loads((ROOT / "docs" / path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise FigureError(f"cannot read docs/{path}: {exc}") from None


def _mean_std(group: dict[str, Any], name: str, spec: str = ".2f") -> str:
    mean, std = group.get(f"{name}_mean"), group.get(f"{name}_std")
    if mean is None:
        return "-"
    return format(mean, spec) + ("" if std is None else f" ± {std:{spec}}")


def ranking(path: str) -> str:
    """The table of ``daq report --compare --format json``, as kept in ``path``."""
    groups = _docs_json(path)["ranking"]["groups"]
    lines = [
        "| reference | # | controller | gains | yaw mean \\|r − y\\| ° | pitch ° | saturated % "
        "| overshoot yaw / pitch % | settling yaw / pitch s |",
        "|---|---:|---|---|---|---|---:|---|---|",
    ]
    for g in groups:
        step = g.get("reference_settings", {}).get("kind") == "step"
        lines.append(
            f"| {g['reference']} | {g['rank']} | {g['controller']} | {g['gains']} "
            f"| {_mean_std(g, 'yaw_mae_deg')} | {_mean_std(g, 'pitch_mae_deg')} "
            f"| {100 * g['saturation_share_mean']:.1f} "
            + (
                f"| {_mean_std(g, 'yaw_overshoot_pct', '.0f')} / "
                f"{_mean_std(g, 'pitch_overshoot_pct', '.0f')} "
                f"| {_mean_std(g, 'yaw_settling_time_s')} / "
                f"{_mean_std(g, 'pitch_settling_time_s')} |"
                if step
                else "| | |"
            )
        )
    return "\n".join(lines)


def ble_table() -> str:
    from benchmarks.bench_ble import table

    return table(json.loads(newest_result("ble-*.json").read_text(encoding="utf-8"))["rows"])


def _result_link(src_uri: str, pattern: str) -> str:
    path = newest_result(pattern)
    target = f"benchmarks/results/{path.name}"
    here = posixpath.dirname(src_uri)
    return f"[`{target}`]({posixpath.relpath(target, here or '.')})"


FIGURES = {
    "plant": plant,
    "plant_table": plant_table,
    "api": api,
    "cli_reference": cli_reference,
    "schedule_keys": schedule_keys,
    "default": default,
    "code": code,
    "result": result,
    "figure": figure,
    "ranking": ranking,
    "ble_table": ble_table,
}


def render(markdown: str, src_uri: str = "index.md") -> str:
    """``markdown`` (the page ``src_uri``) with every ``{{ … }}`` replaced by the figure it
    names."""

    def replace(match: re.Match[str]) -> str:
        if match["literal"]:
            return match[0].replace("{{!", "{{", 1)
        name, args = match["name"], shlex.split(match["args"])
        if name == "result_file":
            return _result_link(src_uri, *args)
        if name not in FIGURES:
            raise FigureError(f"unknown figure {{{{ {name} }}}}: choose from {sorted(FIGURES)}")
        try:
            return str(FIGURES[name](*args))
        except TypeError as exc:
            raise FigureError(f"{{{{ {match[0]} }}}}: {exc}") from None

    return DIRECTIVE.sub(replace, markdown)


def on_files(files: Files, config: MkDocsConfig) -> Files:
    from mkdocs.structure.files import File

    extra = [*BESIDE_THE_CODE, *(f"benchmarks/results/{p.name}" for p in RESULTS.glob("*.json"))]
    for src_uri in extra:
        files.append(File.generated(config, src_uri, abs_src_path=str(ROOT / src_uri)))
    return files


def on_page_markdown(markdown: str, page: Page, **_: Any) -> str:
    if page.file.src_uri in BESIDE_THE_CODE:  # their links into docs/ are the site's own
        markdown = markdown.replace("](../docs/", "](../")
    from mkdocs.exceptions import PluginError

    try:
        return render(markdown, page.file.src_uri)
    except FigureError as exc:
        raise PluginError(f"{page.file.src_uri}: {exc}") from None
