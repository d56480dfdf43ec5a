"""``daq report`` and ``daq plot`` on a campaign folder (``daq schedule``) and a sweep
folder (``daq sweep``'s engine, inline): a campaign's runs as its manifest lists them,
grouped by controller with their labels and seeds; a sweep's table, a row per point.

Every folder here is made by the real commands in this process, on the simulated limb,
with trials of a second or two on the virtual clock.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import daq
from daq.analysis.campaign_plot import campaign_figure, grid_cells
from daq.analysis.listing import listed_recordings
from daq.analysis.sweep_report import not_completed, sweep_table
from daq.campaign.manifest import read_manifest, sha256_of
from daq.campaign.sweep import InlineExecutor, load_sweep, parse_plan, run_sweep
from tests.support import CliResult, assert_one_clear_line, png_size

Cli = Callable[..., CliResult]

SCHEDULE = """
[defaults]
reference = "figure8"
period_s = 1
duration_s = 1
kp = 2.0
ki = 1.5

[[trial]]
label = "hanus"
controller = "svd-hanus"
repeat = 2
seed = 7

[[trial]]
label = "diag"
controller = "diag-pi"

[[trial]]
label = "hanus-kp1"
controller = "svd-hanus"
kp = 1.0
"""
"""Runs 1-2 svd-hanus (a repeat, seeds 7 and 8), 3 diag-pi, 4 svd-hanus again: run order
and controller order differ."""

GROUPED = [
    (1, "hanus-r1", 7, "svd-hanus"),
    (2, "hanus-r2", 8, "svd-hanus"),
    (4, "hanus-kp1", 0, "svd-hanus"),
    (3, "diag", 0, "diag-pi"),
]
"""What the report lists: svd-hanus first (it ran first), each controller in run order."""

SWEEP = """
[trial]
reference = "figure8"
period_s = 1
duration_s = 1
ki = 1.5
[grid]
kp = [0.5, 2.0]
controller = ["svd-hanus", "diag-pi"]
[random]
samples = 2
seed = { integers = [0, 1000] }
[stability]
beta = "off"
"""
"""Eight one-second points: K_P × controller, drawn twice (two seeds)."""


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.support import daq_cli

    folder = tmp_path_factory.mktemp("campaign")
    plan = folder / "small.toml"
    plan.write_text(SCHEDULE)
    out = folder / "runs"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DAQ_JOBS", "1")
        assert daq_cli("schedule", plan, "--out", out) == 0
    return out


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "s"
    run_sweep(parse_plan(SWEEP, "small", "small.toml"), out, InlineExecutor())
    return out


def rows_of(result: CliResult) -> list[dict[str, Any]]:
    assert result.code == 0, result.err
    rows: list[dict[str, Any]] = json.loads(result.out)
    return rows


# --- a campaign ----------------------------------------------------------------------------


def test_a_campaign_lists_its_runs_grouped_by_controller_with_labels_and_seeds(
    cli: Cli, campaign: Path
) -> None:
    rows = rows_of(cli("report", campaign, "-f", "json"))
    assert [(r["run"], r["label"], r["seed"], r["controller"]) for r in rows] == GROUPED
    # Each row is its run's recording, as the manifest names it, and reports as it alone.
    files = {row.run: row.file for row in read_manifest(campaign)}
    for row in rows:
        assert row["recording"] == files[row["run"]]
        alone = rows_of(cli("report", campaign / row["recording"], "-f", "json"))
        assert alone[0]["yaw_error_deg"] == row["yaw_error_deg"]
        assert "run" not in alone[0] and "label" not in alone[0]  # a recording of no campaign
    assert rows[0]["yaw_error_deg"] != rows[1]["yaw_error_deg"]  # the seeds differ


def test_the_table_shows_run_label_and_seed_with_a_break_between_controllers(
    cli: Cli, campaign: Path
) -> None:
    result = cli("report", campaign)
    assert result.code == 0, result.err
    lines = result.out.splitlines()
    assert lines[0].split()[:3] == ["run", "label", "recording"] and "seed" in lines[0]
    body = lines[2:]
    assert [line.split()[:2] for line in body if line] == [
        [str(run), label] for run, label, _, _ in GROUPED
    ]
    assert body.index("") == 3 and body.count("") == 1  # between svd-hanus and diag-pi
    markdown = cli("report", campaign, "-f", "markdown").out.splitlines()
    assert markdown[0].startswith("| run | label | recording |")
    assert [line.split(" | ")[1] for line in markdown[2:]] == [g[1] for g in GROUPED]
    table = list(csv.DictReader(io.StringIO(cli("report", campaign, "-f", "csv").out)))
    assert [(int(r["run"]), r["label"], int(r["seed"])) for r in table] == [g[:3] for g in GROUPED]


def test_a_run_done_again_is_listed_once_by_its_latest_recording(cli: Cli, tmp_path: Path) -> None:
    plan = tmp_path / "abort.toml"
    plan.write_text(
        '[defaults]\nreference = "figure8"\nperiod_s = 1\nduration_s = 1.5\n\n'
        '[[trial]]\nlabel = "ok"\ncontroller = "svd-hanus"\n\n'
        '[[trial]]\nlabel = "stalls"\ncontroller = "diag-pi"\nfaults = "stall@0.2"\n'
        "safety = { stall_s = 0.5 }\n"
    )
    out = tmp_path / "runs"
    assert cli("schedule", plan, "--out", out, "--keep-going").code == 1  # run 2 aborts
    again = cli("schedule", plan, "--out", out, "--keep-going", "--resume", "--retry-aborted")
    assert again.code == 1
    manifest = read_manifest(out)
    assert [row.run for row in manifest] == [1, 2, 2]
    assert manifest[1].set_aside is not None and manifest[2].set_aside is None
    rows = rows_of(cli("report", out, "-f", "json"))
    assert [(r["run"], r["label"], r["exit_status"]) for r in rows] == [
        (1, "ok", "success"),
        (2, "stalls", "abort"),
    ]
    # The latest attempt's recording, not the one set aside (the names may be the same).
    assert rows[1]["recording"] == manifest[2].file
    assert sha256_of(out / manifest[2].file) == manifest[2].sha256 != manifest[1].sha256
    assert (out / str(manifest[1].set_aside)).is_file()


def test_a_run_whose_recording_is_gone_is_named_after_the_others(
    cli: Cli, campaign: Path, tmp_path: Path
) -> None:
    copy = tmp_path / "campaign"
    copy.mkdir()
    for path in campaign.iterdir():
        if path.is_file():
            (copy / path.name).write_bytes(path.read_bytes())
    gone = next(row for row in read_manifest(copy) if row.run == 2)
    (copy / gone.file).unlink()
    result = cli("report", copy)
    assert_one_clear_line(result, "run 2 (hanus-r2)", "not there", "reported the other 3")
    assert [line.split()[0] for line in result.out.splitlines()[2:] if line] == ["1", "4", "3"]
    plotted = cli("plot", copy, "-o", tmp_path / "grid.png")
    assert_one_clear_line(plotted, gone.file, "run 2 (hanus-r2)", "not there")


def test_a_folder_without_a_manifest_reports_as_before(cli: Cli, campaign: Path, tmp_path) -> None:
    plain = tmp_path / "plain"
    plain.mkdir()
    for path in campaign.glob("*.mcap"):
        (plain / path.name).write_bytes(path.read_bytes())
    rows = rows_of(cli("report", plain, "-f", "json"))
    assert [row["recording"] for row in rows] == sorted(p.name for p in plain.glob("*.mcap"))
    assert not {"run", "label", "seed"} & set().union(*rows)
    assert "\n\n" not in cli("report", plain).out  # no groups, no breaks


def test_compare_reads_the_campaigns_runs(cli: Cli, campaign: Path) -> None:
    groups = json.loads(cli("report", campaign, "--compare", "-f", "json").out)["groups"]
    repeated = next(g for g in groups if g["repetitions"] == 2)
    assert repeated["controller"] == "svd-hanus" and repeated["seeds"] == [7, 8]
    assert sum(g["repetitions"] for g in groups) == len(GROUPED)


def test_a_campaign_plots_its_runs_grouped_with_their_labels(
    cli: Cli, campaign: Path, tmp_path: Path
) -> None:
    out = tmp_path / "grid.png"
    result = cli("plot", campaign, "-o", out)
    assert result.code == 0, result.err
    assert "grid of 4 trials" in result.out
    png_size(out)
    listed = listed_recordings([campaign], read_manifest)
    assert [entry.caption for entry in listed] == [
        f"run {run} · {label} · seed {seed}" for run, label, seed, _ in GROUPED
    ]
    figure = campaign_figure(
        [daq.load(entry.path) for entry in listed],
        labels=[entry.caption for entry in listed],
        groups=[entry.controller for entry in listed],
    )
    shown = [ax for ax in figure.axes if ax.get_visible()]
    assert [ax.get_title().splitlines()[0] for ax in shown] == [e.caption for e in listed]
    assert [ax.get_title().splitlines()[1].split()[0] for ax in shown] == [g[3] for g in GROUPED]
    # svd-hanus fills the first row; diag-pi starts the second.
    assert len(figure.axes) == 6
    places = []
    for ax in shown:
        spec = ax.get_subplotspec()
        assert spec is not None
        places.append((spec.rowspan.start, spec.colspan.start))
    assert places == [(0, 0), (0, 1), (0, 2), (1, 0)]


@pytest.mark.parametrize(
    ("groups", "columns", "cells"),
    [
        (["a"] * 3, 3, [0, 1, 2]),
        (["a", "b", "c"], 3, [0, 1, 2]),  # one trial each: filled in turn
        (["a", "a", "b"], 2, [0, 1, 2, None]),
        (["a"] * 3 + ["b"], 3, [0, 1, 2, 3, None, None]),
        (["a"] * 5 + ["b"] * 2, 3, [0, 1, 2, 3, 4, None, 5, 6, None]),
    ],
)
def test_grid_cells_start_each_group_on_a_row(
    groups: list[str], columns: int, cells: list[int | None]
) -> None:
    assert grid_cells(groups) == (columns, cells)


# --- a sweep -------------------------------------------------------------------------------


def test_a_sweep_reports_its_table_grouped_by_controller_with_repetitions(
    cli: Cli, sweep: Path
) -> None:
    frame = load_sweep(sweep)
    rows = rows_of(cli("report", sweep, "-f", "json"))
    assert len(rows) == len(frame) == 8
    assert [r["controller"] for r in rows] == ["svd-hanus"] * 4 + ["diag-pi"] * 4
    for controller in ("svd-hanus", "diag-pi"):
        points = [r["point"] for r in rows if r["controller"] == controller]
        assert points == sorted(points)
    for row in rows:
        point = frame[frame["point"] == row["point"]].iloc[0]
        assert row["yaw_error_deg"] == point["yaw_error_deg"] and row["seed"] == point["seed"]
        kp = f"{row['kp']:g}"
        assert row["label"] == f"kp={kp},controller={row['controller']}-r{row['draw'] + 1}"
    seeds = {r["draw"]: r["seed"] for r in rows}
    assert len(seeds) == 2 and seeds[0] != seeds[1]  # each draw its own seed
    assert set(frame.columns) < set(rows[0])  # every column of the sweep's own table


def test_a_sweeps_table_in_each_format(cli: Cli, sweep: Path) -> None:
    table = cli("report", sweep)
    assert table.code == 0, table.err
    lines = table.out.splitlines()
    assert lines[0].split()[:3] == ["point", "label", "seed"] and "status" in lines[0]
    assert lines.count("") == 1 and len(lines) == 2 + 8 + 1  # a break between controllers
    markdown = cli("report", sweep, "-f", "markdown").out.splitlines()
    assert markdown[0].startswith("| point | label | seed |") and len(markdown) == 2 + 8
    parsed = list(csv.DictReader(io.StringIO(cli("report", sweep, "-f", "csv").out)))
    assert len(parsed) == 8 and parsed[0]["label"].endswith("-r1")
    assert {row["outcome"] for row in parsed} == {"success"}


def test_sweep_table_without_draws_labels_by_grid_values_alone(sweep: Path) -> None:
    frame = load_sweep(sweep)
    frame.attrs["sweep"] = frame.attrs["sweep"] | {"plan": {"samples": 0}}
    table = sweep_table(frame)
    assert table["label"].tolist()[:3] == [
        "kp=0.5,controller=svd-hanus",
        "kp=2,controller=svd-hanus",
        "kp=0.5,controller=svd-hanus",  # the second draw: no -rN when a plan draws once
    ]
    frame.attrs["sweep"] = frame.attrs["sweep"] | {"grid_axes": []}
    assert sweep_table(frame)["label"].iloc[0] == "point 0"


def test_a_sweep_is_reported_alone(cli: Cli, sweep: Path, campaign: Path) -> None:
    assert_one_clear_line(
        cli("report", sweep, campaign), f"{sweep} is a sweep folder", "on its own"
    )


def test_compare_on_a_sweep_needs_its_recordings(cli: Cli, sweep: Path) -> None:
    for option in ("--compare", "--paper"):
        assert_one_clear_line(
            cli("report", sweep, option), "kept no recordings", option, "--keep-recordings"
        )


def test_a_sweep_that_kept_its_recordings_ranks_them(cli: Cli, tmp_path: Path) -> None:
    out = tmp_path / "kept"
    plan = parse_plan(SWEEP.replace("samples = 2", "samples = 1"), "kept", "kept.toml")
    run_sweep(plan, out, InlineExecutor(), keep_recordings=True)
    groups = json.loads(cli("report", out, "--compare", "-f", "json").out)["groups"]
    assert sorted((g["controller"], g["settings"]["kp"]) for g in groups) == [
        ("diag-pi", 0.5),
        ("diag-pi", 2.0),
        ("svd-hanus", 0.5),
        ("svd-hanus", 2.0),
    ]
    assert len(rows_of(cli("report", out, "-f", "json"))) == 4  # its table, not the files


def test_a_sweep_plots(cli: Cli, sweep: Path, tmp_path: Path) -> None:
    result = cli("plot", sweep, "-o", tmp_path / "kp.svg")
    assert result.code == 0, result.err
    assert "lines of 8 trials over kp" in result.out


def test_points_that_did_not_complete_are_counted_with_the_first_reason(sweep: Path) -> None:
    frame = load_sweep(sweep)
    assert not_completed(sweep_table(frame)) == ""
    failed = frame["point"].isin([3, 6])
    frame.loc[failed, "outcome"] = "error"
    frame.loc[failed, "reason"] = "RuntimeError: lost worker"
    note = not_completed(sweep_table(frame))
    assert note.startswith("2 of 8 points did not complete")
    # The first as the table lists it: svd-hanus's points come before diag-pi's.
    assert "point 6 (kp=2,controller=svd-hanus-r2): error: RuntimeError: lost worker" in note


def test_a_sweep_with_no_finished_point_yet_is_an_empty_table(cli: Cli, sweep: Path, tmp_path):
    started = tmp_path / "started"
    started.mkdir()
    (started / "manifest.json").write_bytes((sweep / "manifest.json").read_bytes())
    result = cli("report", started, "-f", "json")
    assert result.code == 0, result.err
    assert json.loads(result.out) == [] and "no point of this sweep has finished" in result.err
