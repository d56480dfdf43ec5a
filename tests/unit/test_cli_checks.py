"""The CLI's checks: settings in range and named as typed, outputs that are what they
say, warnings for trials that cannot give the expected number, summaries that tell the whole
story."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import daq
from daq.core.references import Step
from daq.trial.importer import ImportRequest, import_log
from tests.support import CliResult

Cli = Callable[..., CliResult]


def one_error_line(result: CliResult) -> str:
    assert result.code == 1, (result.code, result.err)
    lines = [line for line in result.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.err
    assert "Traceback" not in result.err
    return lines[0]


# -- item 5: every trial setting in range --------------------------------------------------
@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--duration", "1e12"], ["--duration 1e+12", "tick counter", "4294967295"]),
        (["--duration", "5e7", "--rate", "100"], ["--duration", "tick counter"]),
        (["--kp", "1e6"], ["--kp", "1000"]),
        (["--ki", "5000"], ["--ki", "1000"]),
        (["--seed", "-1"], ["--seed", ">= 0"]),
        (["--label", "x" * 101], ["label", "at most 100"]),
        (["--duration", "nan"], ["--duration"]),
        (["--amplitude", "inf"], ["amplitude"]),
    ],
)
def test_out_of_range_settings_are_refused(
    cli: Cli, tmp_path: Path, args: list[str], fragments: list[str]
) -> None:
    line = one_error_line(cli("run", "--out", tmp_path / "out", *args))
    for fragment in fragments:
        assert fragment in line, line
    assert not (tmp_path / "out").exists()


def test_the_longest_trial_the_tick_counter_holds_is_accepted(cli: Cli, tmp_path: Path) -> None:
    result = cli("run", "--dry-run", "--duration", "4e7", "--rate", "100", "--out", tmp_path)
    assert result.code == 0, result.err


# -- item 11: messages name what the user typed --------------------------------------------
@pytest.mark.parametrize(
    ("args", "option", "internal"),
    [
        (["--max-duty", "2"], "--max-duty", "input_limit"),
        (["--max-duty", "0"], "--max-duty", "input_limit"),
        (["--thermal-window", "-1"], "--thermal-window", "thermal_window_s"),
        (["--thermal-max-duty", "1.5"], "--thermal-max-duty", "thermal_max_mean_duty"),
        (["--angle-limit", "0"], "--angle-limit", "angle_limit_deg"),
        (["--duration", "0"], "--duration", "duration_s"),
        (["--rate", "-5"], "--rate", "rate_hz"),
        (["--kp", "-1"], "--kp", "error: kp must"),
    ],
)
def test_errors_name_the_option_typed(
    cli: Cli, tmp_path: Path, args: list[str], option: str, internal: str
) -> None:
    line = one_error_line(cli("run", "--out", tmp_path / "out", *args))
    assert option in line and internal not in line, line


def test_a_schedule_names_its_own_keys(cli: Cli, tmp_path: Path) -> None:
    plan = tmp_path / "p.toml"
    plan.write_text("[[trial]]\nduration_s = 0\n[trial.safety]\ninput_limit = 2\n")
    line = one_error_line(cli("schedule", plan, "--dry-run"))
    assert "input_limit" in line and "--max-duty" not in line, line


# -- item 8: --out is a .mcap file or a folder --------------------------------------------
@pytest.mark.parametrize("name", ["out.txt", "out.MCAP.bak", "trial.csv"])
def test_an_out_with_another_suffix_is_an_error(cli: Cli, tmp_path: Path, name: str) -> None:
    line = one_error_line(cli("run", "-d", "1", "--out", tmp_path / name))
    assert "--out" in line and ".mcap" in line, line
    assert list(tmp_path.iterdir()) == []


def test_an_existing_folder_is_a_folder_whatever_its_name(cli: Cli, tmp_path: Path) -> None:
    folder = tmp_path / "runs.2026"
    folder.mkdir()
    assert cli("run", "-d", "1", "--out", folder, "-q").code == 0
    assert len(list(folder.glob("*.mcap"))) == 1
    fresh = tmp_path / "fresh"
    assert cli("run", "-d", "1", "--out", fresh, "-q").code == 0
    assert fresh.is_dir() and len(list(fresh.glob("*.mcap"))) == 1


# -- item 9: trials that cannot give the expected number ---------------------------------
def test_a_step_trial_shorter_than_its_step_on_time_warns(cli: Cli, tmp_path: Path) -> None:
    result = cli("run", "-t", "step", "-d", "3", "--out", tmp_path / "s.mcap", "-q")
    assert result.code == 0, result.err
    assert "warning: the trial ends at 3 s, before the step comes on at 6.2 s" in result.err
    dry = cli("run", "-t", "step", "-d", "3", "--out", tmp_path, "--dry-run")
    assert "before the step comes on" in dry.err
    later = cli("report", tmp_path / "s.mcap")
    assert later.code == 0 and "no step error: the trial ended before its hold window" in later.err


def test_a_paper_trial_shorter_than_its_period_warns(cli: Cli, tmp_path: Path) -> None:
    result = cli("run", "-t", "paper", "--period", "30", "-d", "2", "--out", tmp_path / "p.mcap")
    assert result.code == 0, result.err
    assert "warning:" in result.err and "before the paper trajectory's 30 s" in result.err
    full = cli("run", "-t", "paper", "--period", "2", "-d", "2", "--out", tmp_path / "q.mcap")
    assert "warning" not in full.err
    later = cli("report", tmp_path)
    assert "p.mcap: ended at 2 s, before its paper trajectory's 30 s" in later.err
    assert "q.mcap" not in later.err


def _step_log(tmp_path: Path, level: float, name: str) -> Path:
    """A lab-style step log (stepping to -30 deg from 1 s) whose limb settles at ``level``."""
    t = np.arange(0, 6, 0.1)
    y = np.where(t >= 1.0, level, 0.0)
    path = tmp_path / name
    path.write_text("\n".join(f"{a:.2f},{b:.3f},{b:.3f}" for a, b in zip(t, y, strict=True)))
    return path


def test_a_step_the_wrong_way_warns_and_is_left_out_of_the_paper_table(
    cli: Cli, tmp_path: Path
) -> None:
    step = Step(amplitude_deg=-30.0, on_s=1.0, off_s=5.5, window_start_s=1.2)
    runs = tmp_path / "runs"
    good = import_log(
        ImportRequest(_step_log(tmp_path, -28.0, "step_2_1-5.csv"), step=step),
        runs / "good.mcap",
    )
    wrong = import_log(
        ImportRequest(_step_log(tmp_path, +25.0, "step_05_1-5.csv"), step=step),
        runs / "wrong.mcap",
    )
    from daq.analysis.report import report_row, row_warnings

    row = report_row(daq.load(wrong))
    assert row["yaw_error_deg"] == pytest.approx(55.0)
    assert any("yaw went the opposite way" in w for w in row_warnings(row))
    assert row_warnings(report_row(daq.load(good))) == []
    report = cli("report", runs)
    assert report.code == 0 and "went the opposite way" in report.err, report.err
    paper = cli("report", runs, "--paper", "-f", "json")
    assert paper.code == 0, paper.err
    listed = json.loads(paper.out)
    assert [r["recording"] for r in listed] == ["good.mcap"]


# -- item 7: one bad file does not sink the report ----------------------------------------
def test_report_lists_the_readable_and_names_the_unreadable(cli: Cli, tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    assert cli("run", "-d", "1", "--out", runs / "a" / "ok.mcap", "-q").code == 0
    bad = runs / "b" / "bad.mcap"
    bad.parent.mkdir()
    bad.write_bytes(b"not an mcap file at all")
    result = cli("report", runs)
    assert result.code == 1
    assert "a/ok.mcap" in result.out  # the readable one, as a path under the folder named
    line = one_error_line(result)
    assert str(bad) in line and "is not an MCAP file" in line and "reported the other 1" in line
    worse = runs / "b" / "worse.mcap"
    worse.write_bytes(b"")
    both = cli("report", runs, "-f", "json")
    assert both.code == 1
    assert [r["recording"] for r in json.loads(both.out)] == ["a/ok.mcap"]
    warned = [line for line in both.err.splitlines() if line.startswith("warning: ")]
    assert len(warned) == 2 and any(str(worse) in w for w in warned)
    assert both.err.strip().splitlines()[-1].startswith("error: 2 of 3 recordings")


# -- item 12: summaries that tell the whole story -----------------------------------------
def test_version(cli: Cli) -> None:
    result = cli("--version")
    assert result.code == 0 and result.out.strip() == f"daq {daq_version()}"


def daq_version() -> str:
    from importlib.metadata import version

    return version("daq")


def test_report_shows_paths_under_the_folder_named(cli: Cli, tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    for sub in ("one", "two"):
        assert cli("run", "-d", "1", "--out", runs / sub / "same.mcap", "-q").code == 0
    table = cli("report", runs).out
    assert "one/same.mcap" in table and "two/same.mcap" in table


def test_outcome_numbers_are_numbers(cli: Cli, tmp_path: Path) -> None:
    out = tmp_path / "a.mcap"
    assert cli("run", "-d", "1", "--out", out, "-q").code == 0
    outcome = daq.load(out).attrs["outcome"]
    assert outcome["ticks"] == 100 and isinstance(outcome["ticks"], int)
    assert isinstance(outcome["overruns"], int)
    assert isinstance(outcome["max_lateness_s"], float)
    assert outcome["end_time_s"] == pytest.approx(0.99)


def test_an_aborted_run_says_why_in_json(cli: Cli, tmp_path: Path) -> None:
    out = tmp_path / "abort.mcap"
    result = cli(
        "run",
        "-t",
        "step",
        "--step-on",
        "0",
        "--angle-limit",
        "2",
        "-d",
        "10",
        "--out",
        out,
        "--json",
    )
    assert result.code == 1
    row = json.loads(result.out)
    assert row["exit_status"] == "abort"
    assert "beyond" in row["reason"] or "limit" in row["reason"], row["reason"]
    text = cli("report", out, "-f", "json").out
    assert json.loads(text)[0]["reason"] == row["reason"]


# -- item 13: replays that cannot cover what is asked ------------------------------------
def test_a_replay_longer_than_its_recording_says_so_up_front(cli: Cli, tmp_path: Path) -> None:
    original = tmp_path / "short.mcap"
    assert cli("run", "-d", "2", "--out", original, "-q").code == 0
    result = cli(
        "run",
        "--driver",
        "replay",
        "--from",
        original,
        "--duration",
        "5",
        "--out",
        tmp_path / "r.mcap",
        "-q",
    )
    assert "warning:" in result.err and "holds 2 s of samples, shorter than the 5 s" in result.err
    plain = cli("run", "--driver", "replay", "--from", original, "--out", tmp_path / "s.mcap")
    assert plain.code == 0 and "warning" not in plain.err, plain.err


def test_a_replay_of_a_cut_short_recording_says_so_up_front(cli: Cli, tmp_path: Path) -> None:
    original = tmp_path / "long.mcap"
    assert cli("run", "-d", "20", "--out", original, "-q").code == 0
    cut = tmp_path / "cut.mcap"
    data = original.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert daq.load(cut).attrs["outcome"] is None
    result = cli("run", "--driver", "replay", "--from", cut, "--out", tmp_path / "r.mcap", "-q")
    assert "warning:" in result.err and "was cut short" in result.err, result.err


# -- item 20: logging --------------------------------------------------------------------
def test_verbose_and_quiet_logging(cli: Cli, tmp_path: Path) -> None:
    plan = tmp_path / "p.toml"
    plan.write_text("[[trial]]\nduration_s = 0.5\n[[trial]]\nduration_s = 0.5\n")
    result = cli("-v", "schedule", plan, "--out", tmp_path / "runs")
    assert result.code == 0, result.err
    assert "[1/2]" in result.err and "[2/2]" in result.err
    assert os.path.isdir(tmp_path / "runs")


@pytest.mark.parametrize("name", ["one.mcap", "runs.txt"])
def test_a_schedule_records_to_a_folder(cli: Cli, tmp_path: Path, name: str) -> None:
    plan = tmp_path / "p.toml"
    plan.write_text("[[trial]]\nduration_s = 0.5\n[[trial]]\nduration_s = 0.5\n")
    line = one_error_line(cli("schedule", plan, "--out", tmp_path / name))
    assert "--out" in line and ("folder" in line or ".mcap" in line), line
    assert not (tmp_path / name).exists()


def test_shell_completion_is_offered(cli: Cli) -> None:
    out = cli("--help").out
    assert "--install-completion" in out and "--version" in out and "--verbose" in out
