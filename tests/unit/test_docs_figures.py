"""The docs' figures come from the code and from result files (``docs/hooks/figures.py``):
each kind of figure renders the value its source holds, a figure nothing produces is an
error, and every page of the docs renders."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from daq.cli import app
from daq.sim.params import DEFAULT_PLANT_FILE
from tests.support import REPO, docs_figures


@pytest.fixture(scope="module")
def figures() -> Any:
    return docs_figures()


def test_a_plant_figure_is_the_shipped_files_value(figures: Any) -> None:
    shipped = json.loads(DEFAULT_PLANT_FILE.read_text(encoding="utf-8"))
    relax = shipped["bend"]["offset_relax_per_s"]
    assert figures.render("r = {{ plant bend.offset_relax_per_s .6g }} /s") == f"r = {relax:.6g} /s"
    gains = figures.render("{{ plant bend.gain_deg .3f }}")
    assert gains == ", ".join(f"{g:.3f}" for g in shipped["bend"]["gain_deg"])
    table = figures.render("{{ plant_table }}")
    assert "| `bend.offset_relax_per_s` | " + f"{relax:.4g} |" in table


def test_a_default_is_the_commands_own(figures: Any) -> None:
    import typer

    run = typer.main.get_command(app).commands["run"]  # type: ignore[attr-defined]
    kp = next(p.default for p in run.params if "--kp" in p.opts)
    assert figures.render("{{ default run --kp g }}") == f"{kp:g}"
    assert figures.render("{{ default run --controller }}") == "svd-hanus"


def test_a_code_figure_is_the_constant_or_the_parameters_default(figures: Any) -> None:
    from daq.analysis.paper import PAPER_TABLE1
    from daq.cli.console import ProgressDisplay
    from daq.core.references import Step

    assert figures.render("{{ code daq.core.references.Step.on_s g }}") == f"{Step.on_s:g}"
    every = ProgressDisplay().line_every_s
    assert (
        figures.render("{{ code daq.cli.console.ProgressDisplay(line_every_s) g }}") == f"{every:g}"
    )
    row = next(v for v in PAPER_TABLE1 if v.kp == 2.0 and v.duration_s == 30.0)
    picked = "{{ code daq.analysis.paper.PAPER_TABLE1[kp=2.0,duration_s=30.0].pitch_deg }}"
    assert figures.render(picked) == f"{row.pitch_deg:.4g}"


def _results(folder: Path, name: str, record: dict[str, Any]) -> None:
    folder.mkdir(exist_ok=True)
    (folder / name).write_text(json.dumps(record), encoding="utf-8")


def test_a_result_figure_is_the_newest_files(
    figures: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(figures, "RESULTS", tmp_path)
    _results(tmp_path, "soak-20260101-0900.json", {"figures": {"samples_lost": 7}})
    _results(tmp_path, "soak-20260102-0900.json", {"figures": {"samples_lost": 0}})
    rows = {"rows": [{"rate_hz": 50.0, "p99": 1.5}, {"rate_hz": 100.0, "p99": 2.25}]}
    _results(tmp_path, "ble-20260101-0900.json", rows)
    assert figures.render("{{ result soak-*.json figures.samples_lost }}") == "0"
    assert figures.render("{{ result ble-*.json rows[1].p99 }}") == "2.25"
    assert figures.render("{{ result ble-*.json rows[rate_hz=50.0].p99 .2f }}") == "1.50"
    link = figures.render("{{ result_file soak-*.json }}", "guide/real-limbs.md")
    assert link == (
        "[`benchmarks/results/soak-20260102-0900.json`]"
        "(../benchmarks/results/soak-20260102-0900.json)"
    )


@pytest.mark.parametrize(
    ("page", "named"),
    [
        ("{{ plant bend.no_such_thing }}", "no parameter 'bend.no_such_thing'"),
        ("{{ default run --no-such-option }}", "has no option --no-such-option"),
        ("{{ code daq.core.references.Step.no_such }}", "no 'daq.core.references.Step.no_such'"),
        ("{{ result no-such-*.json figures.x }}", "no result file"),
        ("{{ made_up }}", "unknown figure"),
    ],
)
def test_a_figure_nothing_produces_is_an_error(figures: Any, page: str, named: str) -> None:
    with pytest.raises(figures.FigureError, match=named.replace("(", r"\(").replace("[", r"\[")):
        figures.render(page)


def test_a_literal_directive_is_shown_as_written(figures: Any) -> None:
    assert figures.render("`{{! plant bend.lag_s }}`") == "`{{ plant bend.lag_s }}`"


def test_every_page_of_the_docs_renders(figures: Any) -> None:
    docs = REPO / "docs"
    pages = [p for p in docs.rglob("*.md") if "hooks" not in p.parts]
    pages += [REPO / uri for uri in figures.BESIDE_THE_CODE]
    assert len(pages) > 20
    for page in pages:
        text = page.read_text(encoding="utf-8")
        rendered = figures.render(text, page.relative_to(REPO).as_posix())
        assert "{{" not in rendered.replace("{{!", "").replace("`{{", ""), page


def test_the_api_reference_has_a_page_for_each_package_and_each_public_name(figures: Any) -> None:
    pages = {p.stem for p in (REPO / "docs" / "reference" / "api").glob("*.md")}
    assert pages == set(figures.API_PACKAGES)
    blocks = figures.render("{{ api daq.sim }}")
    import daq.sim

    for name in daq.sim.__all__:  # each defined in daq.sim, so documented on its page
        assert f".{name}\n" in blocks, name
    core_only = figures.render("{{ api daq }}")  # daq re-exports: linked, not repeated
    assert "[`DaqError`][daq.core.errors.DaqError]" in core_only
    assert "::: daq.core.errors.DaqError" not in core_only
