from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest
import typer.main

import daq
from controllers import CONTROLLERS, controller_names
from daq.cli import COMMANDS, GROUPS, app, make_app
from tests.support import assert_one_clear_line


def test_the_readme_trial_records_six_thousand_samples(cli, tmp_path: Path) -> None:
    out = tmp_path / "fig8.mcap"
    result = cli(
        "run", "--controller", "svd-hanus", "--traj", "figure8", "--duration", "60", "--out", out
    )
    assert result.code == 0, result.err
    frame = daq.load(out)
    assert len(frame) == 6000
    assert "mean abs error" in result.out and str(out) in result.out


def test_all_controllers_run_and_report_one_row_each(cli, tmp_path: Path) -> None:
    for name in CONTROLLERS:
        result = cli("run", "-c", name, "-t", "figure8", "-d", "10", "--out", tmp_path, "--quiet")
        assert result.code == 0, (name, result.err)
    report = cli("report", tmp_path, "--format", "json")
    assert report.code == 0, report.err
    rows = json.loads(report.out)
    assert sorted(r["controller"] for r in rows) == sorted(CONTROLLERS)
    for row in rows:
        assert math.isfinite(row["yaw_error_deg"]) and math.isfinite(row["pitch_error_deg"])
        assert row["samples"] == 1000 and row["exit_status"] == "success"


def test_report_formats(cli, tmp_path: Path) -> None:
    cli("run", "-t", "step", "-d", "20", "--out", tmp_path / "s.mcap", "--quiet")
    for fmt, probe in [("csv", "recording,"), ("markdown", "| recording |"), ("table", "s.mcap")]:
        result = cli("report", tmp_path, "--format", fmt)
        assert result.code == 0 and probe in result.out, (fmt, result.out)
    row = json.loads(cli("report", tmp_path, "-f", "json").out)[0]
    assert row["metric"] == "step"


def strict_json(text: str) -> object:
    def refuse(constant: str) -> None:
        raise ValueError(f"not JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_json_output_is_valid_json_even_without_a_metric(cli, tmp_path: Path) -> None:
    # A 2 s step trial ends before its hold window: no step error, so null, not NaN.
    out = tmp_path / "short.mcap"
    row = strict_json(cli("run", "-t", "step", "-d", "2", "--out", out, "--json").out)
    assert isinstance(row, dict) and row["yaw_error_deg"] is None
    assert row.pop("engine") == "kernel"  # what ran it: said by daq run, not by the report
    assert strict_json(cli("report", out, "-f", "json").out) == [row]


def test_run_json_summary_matches_the_report(cli, tmp_path: Path) -> None:
    out = tmp_path / "a.mcap"
    summary = json.loads(cli("run", "-d", "5", "--out", out, "--json").out)
    row = json.loads(cli("report", out, "-f", "json").out)[0]
    assert summary.pop("engine") == "kernel"
    assert summary == row


def test_dry_run_touches_nothing(cli, tmp_path: Path) -> None:
    result = cli("run", "--dry-run", "--out", tmp_path, "-c", "diag-pi")
    assert result.code == 0
    assert json.loads(result.out)["controller"] == "diag-pi"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["-t", "spiral"], ["spiral", "step", "figure8", "circle", "paper", "CSV"]),
        (["-d", "0"], ["duration", "positive"]),
        (["-d", "-3"], ["duration"]),
        (["--rate", "0"], ["rate", "positive"]),
        (["--rate", "-100"], ["rate"]),
        (["--kp", "-1"], ["kp"]),
        (["--max-duty", "2"], ["--max-duty", "a duty in (0, 1]", "got 2"]),
        (["-t", "missing.csv"], ["missing.csv", "no such file"]),
    ],
)
def test_bad_run_options_give_one_line_and_no_file(
    cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], fragments: list[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    result = cli("run", "--out", tmp_path / "out", *args)
    assert_one_clear_line(result, *fragments)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["-c", "pid-deluxe"], ["pid-deluxe", *CONTROLLERS]),
        (["--pi-form", "series"], ["series", "standard", "parallel"]),
        (["--driver", "warp"], ["warp", "sim", "replay", "serial", "ble"]),
        (["--plant-units", "furlongs"], ["furlongs", "si", "lab-mm", "identified"]),
    ],
)
def test_a_choice_not_offered_is_a_usage_error_naming_the_choices(
    cli, tmp_path: Path, args: list[str], fragments: list[str]
) -> None:
    result = cli("run", "--out", tmp_path / "out", *args)
    assert result.code == 2, result.err
    lines = result.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert "daq run --help" in lines[0]
    assert not (tmp_path / "out").exists()


def test_an_unknown_option_is_one_line_too(cli) -> None:
    result = cli("run", "--nope")
    assert result.code == 2 and result.err.count("\n") == 1, result.err
    assert result.err.startswith("error: No such option: --nope")
    bare = cli()
    assert bare.code == 2 and "Usage: daq" in bare.out and bare.err == ""


def test_help_lists_the_real_choices(cli, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")
    out = cli("run", "--help").out
    assert f"<{'|'.join(controller_names())}>" in out
    assert "<svd-hanus|svd-pi|diag-pi|open-loop" in out
    assert "<sim|replay|serial|ble>" in out


def test_malformed_command_file(cli, tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0,0\n0.2,1\n")
    result = cli("run", "-t", bad, "--out", tmp_path / "out")
    assert_one_clear_line(result, f"{bad}:2", "expected 3 columns")
    assert not (tmp_path / "out").exists()


def test_existing_recording_is_not_overwritten(cli, tmp_path: Path) -> None:
    out = tmp_path / "keep.mcap"
    assert cli("run", "-d", "1", "--out", out, "-q").code == 0
    before = out.read_bytes()
    assert_one_clear_line(cli("run", "-d", "1", "--out", out, "-q"), "exists", "--overwrite")
    assert out.read_bytes() == before
    assert cli("run", "-d", "2", "--out", out, "-q", "--overwrite").code == 0


def test_report_on_missing_or_corrupt_recordings(cli, tmp_path: Path) -> None:
    assert_one_clear_line(cli("report", tmp_path / "none.mcap"), "no such recording")
    assert_one_clear_line(cli("report", tmp_path), "holds no .mcap recordings")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + os.urandom(300))
    assert_one_clear_line(cli("report", bad), str(bad))
    usage = cli("report", tmp_path, "-f", "yaml")
    assert usage.code == 2 and "yaml" in usage.err and "markdown" in usage.err
    assert usage.err.count("\n") == 1


def test_a_trial_of_a_plant_file(cli, tmp_path: Path) -> None:
    plant = tmp_path / "plant.json"
    plant.write_text('{"actuators": {"cooling_time_s": 2.0}}')
    out = tmp_path / "p.mcap"
    assert cli("run", "-d", "2", "--plant", plant, "--out", out, "-q").code == 0
    assert daq.load(out).attrs["trial"]["driver"]["plant"]["actuators"]["cooling_time_s"] == 2.0
    plant.write_text('{"actuators": {"cooling_time_s": -2.0}}')
    assert_one_clear_line(
        cli("run", "--plant", plant, "--out", tmp_path / "q.mcap"), str(plant), "cooling_time_s"
    )


@pytest.mark.parametrize("name", [*COMMANDS, *GROUPS])
def test_a_command_run_by_name_gets_an_app_of_its_own_that_parses_and_helps_alike(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """``main`` gives the command it runs an app with only that command (start-up): its help,
    options and all, is the whole app's."""
    helps = []
    for whole in (app, make_app(name)):
        whole(args=[name, "--help"], prog_name="daq", standalone_mode=False)
        helps.append(capsys.readouterr().out)
    assert helps[0] == helps[1]
    assert f"Usage: daq {name}" in helps[0]
    solo = typer.main.get_command(make_app(name))
    assert list(getattr(solo, "commands", {})) == [name]
