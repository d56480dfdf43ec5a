"""Bad input is one clear line and loses nothing; what the CLI prints says what it means:
outputs that cannot be written, values no limb gives, damaged recordings, words that misled,
and output files with the mode the umask gives."""

from __future__ import annotations

import io
import os
import signal
import stat
import struct
from collections.abc import Callable, Iterator
from pathlib import Path

import pandas as pd
import pytest
from mcap.reader import make_reader

import daq
from daq.cli import main
from daq.cli.console import summary_lines
from daq.core.clock import VirtualClock
from daq.testing import ScriptedDriver
from daq.trial.runner import execute
from daq.trial.spec import TrialSpec
from tests.support import CliResult, assert_one_clear_line, synthetic_run

Cli = Callable[..., CliResult]

STEP_OPTIONS = ("--step-on", "1", "--step-off", "5", "--target", "-30")


def lab_step_log(folder: Path, *, yaw_at_row_20: str | None = None) -> Path:
    """A short lab-style step log (``host_time_s,yaw_deg,pitch_deg``)."""
    rows = [f"{0.1 * i:.2f},{-1.0 * i:.3f},{-0.5 * i:.3f}" for i in range(60)]
    if yaw_at_row_20 is not None:
        rows[19] = f"1.90,{yaw_at_row_20},-9.5"
    path = folder / "step_2_1-5.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


# -- outputs that cannot be written ------------------------------------------------------
@pytest.fixture
def blocker(tmp_path: Path) -> Path:
    """A file where a folder is expected."""
    path = tmp_path / "a-file"
    path.write_text("not a folder")
    return path


def _import(cli: Cli, tmp_path: Path, out: Path) -> CliResult:
    return cli("import", lab_step_log(tmp_path), *STEP_OPTIONS, "--out", out)


def _model_check(cli: Cli, tmp_path: Path, out: Path) -> CliResult:
    inputs, outputs = synthetic_run(tmp_path, 1, seconds=4.0)
    return cli("model", "check", "--inputs", inputs, "--outputs", outputs, "--out", out)


def _export(cli: Cli, tmp_path: Path, out: Path) -> CliResult:
    return cli("export", "controller", "--out", out)


def _run(cli: Cli, tmp_path: Path, out: Path) -> CliResult:
    return cli("run", "-d", "0.5", "-q", "--out", out)


NOWHERE = Path("/proc/camp")
"""A folder that cannot be made, even by root."""


@pytest.mark.parametrize(
    ("command", "out", "fragments"),
    [
        (_import, NOWHERE, ["--out /proc/camp", "cannot make the folder /proc/camp"]),
        (_import, NOWHERE / "x.mcap", ["cannot make the folder /proc/camp"]),
        (_import, "BLOCKER/x.mcap", ["a-file is a file, not a folder"]),
        (_model_check, NOWHERE / "x.csv", ["the folder /proc/camp does not exist"]),
        (_model_check, "BLOCKER/x.csv", ["a-file is a file, not a folder"]),
        (_model_check, "TMP/missing/x.csv", ["missing does not exist"]),
        (_export, "TMP/x.mcap", ["--out", "a C header", ".h"]),
        (_export, NOWHERE / "c.h", ["the folder /proc/camp does not exist"]),
        (_run, "BLOCKER/x.mcap", ["--out", "a-file is a file, not a folder"]),
    ],
)
@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc")
def test_an_output_that_cannot_be_written_is_one_clear_line(
    cli: Cli,
    tmp_path: Path,
    blocker: Path,
    command: Callable[[Cli, Path, Path], CliResult],
    out: str | Path,
    fragments: list[str],
) -> None:
    target = Path(str(out).replace("BLOCKER", str(blocker)).replace("TMP", str(tmp_path)))
    line = assert_one_clear_line(command(cli, tmp_path, target), *fragments)
    assert "exists" not in line
    assert not (tmp_path / "missing").exists() and not target.exists()
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


# -- output files get the umask's mode ---------------------------------------------------
@pytest.fixture
def umask_027() -> Iterator[None]:
    previous = os.umask(0o027)
    try:
        yield
    finally:
        os.umask(previous)


def _plot(cli: Cli, tmp_path: Path) -> Path:
    recording = tmp_path / "r.mcap"
    assert cli("run", "-d", "0.5", "-q", "--out", recording).code == 0
    out = tmp_path / "figure.png"
    assert cli("plot", recording, "--out", out).code == 0
    return out


def _schedule_manifest(cli: Cli, tmp_path: Path) -> Path:
    plan = tmp_path / "plan.toml"
    plan.write_text("[[trial]]\nduration_s = 0.5\n")
    assert cli("schedule", plan, "--out", tmp_path / "campaign").code == 0
    return tmp_path / "campaign" / "manifest.jsonl"


def _writes(
    command: Callable[[Cli, Path, Path], CliResult], name: str
) -> Callable[[Cli, Path], Path]:
    def write(cli: Cli, tmp_path: Path) -> Path:
        result = command(cli, tmp_path, tmp_path / name)
        assert result.code == 0, result.err
        return tmp_path / name

    return write


WRITERS: dict[str, Callable[[Cli, Path], Path]] = {
    "daq run's recording": _writes(_run, "r.mcap"),
    "daq import's recording": _writes(_import, "i.mcap"),
    "daq export's header": _writes(_export, "c.h"),
    "daq model check --out": _writes(_model_check, "m.csv"),
    "daq plot's figure": _plot,
    "a schedule's manifest": _schedule_manifest,
}


@pytest.mark.parametrize("writer", list(WRITERS))
@pytest.mark.usefixtures("umask_027")
def test_every_output_file_gets_the_mode_open_would_give_it(
    cli: Cli, tmp_path: Path, writer: str
) -> None:
    path = WRITERS[writer](cli, tmp_path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o640, oct(path.stat().st_mode)


# -- daq run: numbers too large, a plant no limb has, what a dry run shows ---------------
@pytest.mark.parametrize("extra", [(), ("--dry-run",)])
def test_a_duration_whose_tick_count_overflows_is_one_clear_line(
    cli: Cli, tmp_path: Path, extra: tuple[str, ...]
) -> None:
    result = cli("run", "-d", "1e308", "--out", tmp_path / "out", *extra)
    assert_one_clear_line(result, "--duration 1e+308", "tick counter", "4294967295")
    assert not (tmp_path / "out").exists()


def test_a_plant_file_no_limb_could_have_is_named_as_the_plant(cli: Cli, tmp_path: Path) -> None:
    plant = tmp_path / "plant.json"
    plant.write_text('{"actuators": {"cooling_time_s": 1e308}}')
    for units in ("default", "identified"):
        result = cli("run", "--plant", plant, "--plant-units", units, "-d", "1", "--out", tmp_path)
        line = assert_one_clear_line(result, f"--plant {plant}", "singular")
        assert "controller settings" not in line
    assert not list(tmp_path.glob("*.mcap"))
    given = ("--plant-units", "identified", "--plant-matrix", "30,30;30,-30")  # G not from it
    assert cli("run", "--plant", plant, *given, "-d", "0.5", "-q", "--out", tmp_path).code == 0


def test_a_schedule_names_a_plant_file_no_limb_could_have_as_the_plant(
    cli: Cli, tmp_path: Path
) -> None:
    plant = tmp_path / "plant.json"
    plant.write_text('{"actuators": {"cooling_time_s": 1e308}}')
    plan = tmp_path / "plan.toml"
    plan.write_text(f'[[trial]]\nlabel = "a"\nplant = "{plant}"\n')
    result = cli("schedule", plan, "--out", tmp_path / "camp")
    line = assert_one_clear_line(result, f"plant {plant}", "barely bends")
    assert "controller settings" not in line
    assert not (tmp_path / "camp").exists()


def test_a_dry_run_shows_the_reference_values_that_will_be_used(cli: Cli, tmp_path: Path) -> None:
    import json

    figure8 = json.loads(cli("run", "--dry-run", "--out", tmp_path).out)
    assert (figure8["amplitude_deg"], figure8["period_s"]) == (45.0, 20.0)
    assert figure8["step_on_s"] is None
    step = json.loads(cli("run", "--dry-run", "-t", "step", "--out", tmp_path).out)
    assert (step["amplitude_deg"], step["step_on_s"], step["step_off_s"]) == (30.0, 6.2, 16.8)
    assert step["step_window_start_s"] == pytest.approx(6.4) and step["period_s"] is None
    given = json.loads(cli("run", "--dry-run", "--period", "7", "--out", tmp_path).out)
    assert given["period_s"] == 7.0
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("option", ["--period", "--amplitude"])
def test_a_reference_setting_is_named_as_its_option(cli: Cli, tmp_path: Path, option: str) -> None:
    assert_one_clear_line(cli("run", option, "0", "--out", tmp_path), f"error: {option} must")


# -- values no limb gives, damaged recordings --------------------------------------------
@pytest.mark.parametrize("yaw", ["1e308", "-181", "9999.5"])
def test_import_refuses_a_bend_beyond_the_sensors_range(cli: Cli, tmp_path: Path, yaw: str) -> None:
    log = lab_step_log(tmp_path, yaw_at_row_20=yaw)
    result = cli("import", log, *STEP_OPTIONS, "--out", tmp_path / "runs")
    assert_one_clear_line(result, f"{log}:20:", "yaw_deg", "beyond ±180")
    assert not (tmp_path / "runs").exists()


def test_the_report_shows_huge_numbers_in_a_few_characters() -> None:
    from daq.analysis.report import PAPER_COLUMNS, render

    row = {"recording": "x.mcap", "kp": 2.0, "yaw_error_deg": 1e308, "pitch_error_deg": -2e7}
    table = render(pd.DataFrame([row]), "table")
    assert "1e+308" in table and "-2e+07" in table
    assert max(map(len, table.splitlines())) < 80
    paper = render(pd.DataFrame([{"yaw_diff_deg": 1e300}]), "markdown", PAPER_COLUMNS)
    assert "+1e+300" in paper
    summary = {
        "recording": "x.mcap",
        "controller": "svd-hanus",
        "reference": "figure8",
        "kp": 2.0,
        "ki": 1.5,
        "samples": 3,
        "duration_s": 1.0,
        "metric": "trajectory",
        "yaw_error_deg": 1e308,
        "pitch_error_deg": 1.0,
        "saturation_share": 0.0,
        "overruns": 0,
        "exit_status": "success",
        "reason": "completed",
    }
    assert max(map(len, summary_lines(summary))) < 80


@pytest.fixture(scope="module")
def five_seconds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("damaged") / "five.mcap"
    assert daq_exit("run", "-d", "5", "-q", "--out", path) == 0
    return path


def daq_exit(*args: str | Path) -> int:
    try:
        main([str(a) for a in args])
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


@pytest.mark.parametrize(("chunk", "change"), [(1, 10**6), (1, 50), (3, 10**6), (3, 50)])
def test_a_complete_file_with_a_damaged_chunk_length_is_damaged_not_cut_short(
    cli: Cli, tmp_path: Path, five_seconds: Path, chunk: int, change: int
) -> None:
    with open(five_seconds, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    start = summary.chunk_indexes[chunk].chunk_start_offset
    data = bytearray(five_seconds.read_bytes())
    (length,) = struct.unpack_from("<Q", data, start + 1)
    struct.pack_into("<Q", data, start + 1, length + change)  # runs past the file, or not
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    line = assert_one_clear_line(cli("report", damaged), "damaged.mcap: is damaged at byte")
    assert f"{start}" in line and "not cut short" in line
    # A file truly cut short mid-write still loads what it has, as incomplete.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(five_seconds.read_bytes()[: start + 20])
    frame = daq.load(cut)
    assert frame.attrs["complete"] is False and 0 < len(frame) < 500


# -- words that misled ---------------------------------------------------------------------
def test_a_refused_choice_does_not_say_value_error(cli: Cli, tmp_path: Path) -> None:
    for args in (["run", "-c", "bogus"], ["report", "-f", "bogus", str(tmp_path)]):
        result = cli(*args)
        assert result.code == 2 and "'bogus' is not one of" in result.err
        assert "Value error" not in result.err


@pytest.mark.parametrize("command", [["run"], ["report"], ["stability"], ["golden", "check"]])
def test_help_shows_no_value_for_a_flag(cli: Cli, command: list[str]) -> None:
    result = cli(*command, "--help")
    assert result.code == 0 and "--help" in result.out
    assert "<bool>" not in result.out
    if command == ["run"]:
        assert "<float>" in result.out  # an option that takes a value still shows its type


def test_a_limit_just_below_a_failing_kp_is_not_printed_as_that_kp() -> None:
    from controllers.stability import GainLimit
    from daq.cli.stability import _limit_text

    below_two = GainLimit(1.999998, 0.01, 100.0, "limit", None, None)
    assert _limit_text(below_two) == "1.9999"
    assert _limit_text(GainLimit(2.0, 0.01, 100.0, "limit", None, None)) == "2.0000"


@pytest.fixture
def ctrl_c_deliverable() -> Iterator[None]:
    """Ctrl-C as a terminal delivers it (a suite started in the background ignores it)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@pytest.mark.usefixtures("ctrl_c_deliverable")
def test_an_interrupted_trial_is_interrupted_not_aborted(cli: Cli, tmp_path: Path) -> None:
    def ctrl_c_at(tick: int) -> None:
        if tick == 40:
            signal.raise_signal(signal.SIGINT)

    spec = TrialSpec(duration_s=1.0, reference="step", step_on_s=0.0)
    driver = ScriptedDriver(VirtualClock(yield_every=8), fail_at=lambda tick: ctrl_c_at(tick))
    report = execute(spec, tmp_path / "t.mcap", driver=driver)
    assert report.row["exit_status"] == "interrupted"
    assert "exit status     interrupted (Ctrl-C)" in summary_lines(report.row)
    later = cli("report", tmp_path / "t.mcap")
    assert later.code == 0 and "interrupted" in later.out and "abort" not in later.out


def test_open_loop_shows_no_gains(cli: Cli, tmp_path: Path) -> None:
    run = cli("run", "-c", "open-loop", "-d", "1", "-q", "--out", tmp_path / "o.mcap")
    assert run.code == 0, run.err
    assert "open-loop on figure8\n" in run.out + "\n" and "kp" not in run.out
    table = cli("report", tmp_path / "o.mcap").out.splitlines()
    headings, row = table[0].split(), table[2].split()
    assert row[headings.index("kp")] == "-" and row[headings.index("ki")] == "-"


def test_report_into_a_closed_pipe_exits_quietly(
    tmp_path: Path, five_seconds: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    class ClosedPipe(io.StringIO):
        def write(self, text: str) -> int:
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr("sys.stdout", ClosedPipe())
    with pytest.raises(SystemExit) as info:
        main(["report", str(five_seconds)])
    assert info.value.code == 0
    assert capsys.readouterr().err == ""


def test_report_paper_lists_only_the_papers_controller(cli: Cli, tmp_path: Path) -> None:
    for controller in ("svd-hanus", "diag-pi", "svd-pi", "open-loop"):
        out = tmp_path / f"{controller}.mcap"
        args = ("-t", "paper", "--period", "15", "-d", "15", "-q", "--out", out)
        assert cli("run", "-c", controller, *args).code == 0
    lines = cli("report", tmp_path, "--paper").out.splitlines()
    assert lines[0].split()[:2] == ["table", "controller"]
    assert len(lines) == 3 and lines[2].split()[:3] == ["Table", "1", "svd-hanus"]
