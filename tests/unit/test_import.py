from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import daq
from daq.analysis.metrics import summary
from daq.core.errors import ConfigError, InputFileError
from daq.core.references import Step
from daq.trial.importer import ImportRequest, held_reference, import_log, parse_lab_name
from daq.trial.spec import TrialSpec, run_trial


@pytest.mark.parametrize(
    ("name", "kp", "ki", "period"),
    [
        ("trajectory-test-output-05_1-5_slow_08-10-2021_13-46-24.csv", 0.5, 1.5, 120.0),
        ("trajectory-test-output-2_1-5_vvfast_08-10-2021_14-01-27.csv", 2.0, 1.5, 15.0),
        ("trajectory-test-output-2_1-5_vfast_x.csv", 2.0, 1.5, 30.0),
        ("step_05_1-5.csv", 0.5, 1.5, None),
        ("step_2_1-5.csv", 2.0, 1.5, None),
        ("my_log.csv", None, None, None),
        # A date is not a gain token: only the lab's token at its place counts.
        ("trajectory-test-output-run-1-30-09-2021_12-24-55.csv", None, None, None),
        ("run_2_1-5.csv", None, None, None),
        ("trajectory-test-output-fast_2_1-5.csv", None, None, None),
    ],
)
def test_gains_and_duration_from_lab_file_names(
    name: str, kp: float | None, ki: float | None, period: float | None
) -> None:
    parsed = parse_lab_name(name)
    assert (parsed.kp, parsed.ki, parsed.period_s) == (kp, ki, period)


def test_reference_is_the_last_command_strictly_before_each_log_time() -> None:
    commands = np.array([[0.0, 1.0, 2.0], [0.2, 3.0, 4.0], [0.4, 5.0, 6.0]])
    t = np.array([0.0, 0.1, 0.2, 0.25, 0.4, 9.0])
    ref = held_reference(t, commands)
    np.testing.assert_array_equal(ref[:, 0], [0.0, 1.0, 1.0, 3.0, 3.0, 5.0])


def write_log(path: Path, rows: list[str]) -> Path:
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture
def lab_log(tmp_path: Path) -> Path:
    t0 = 1633715718.4
    rows = [
        f"{t0 + 0.1 * i:.4f},{10 * math.sin(i / 10):.6f},{-5.0 + 0.01 * i:.6f}" for i in range(100)
    ]
    return write_log(tmp_path / "trajectory-test-output-2_1-5_fast_x.csv", rows)


@pytest.fixture
def command_file(tmp_path: Path) -> Path:
    return write_log(tmp_path / "cmd.csv", [f"{0.2 * i:.1f},{i:.1f},{-i:.1f}" for i in range(60)])


def test_an_imported_log_is_a_recording_like_ours(
    tmp_path: Path, lab_log: Path, command_file: Path
) -> None:
    out = import_log(ImportRequest(lab_log, commands=command_file), tmp_path / "imported.mcap")
    frame = daq.load(out)
    assert len(frame) == 100
    np.testing.assert_allclose(frame["time_s"], np.arange(100) * 0.1, atol=1e-4)
    # The commands ran on the limb and were not logged: unknown, not invented.
    assert frame["u1"].isna().all() and frame["lateness_s"].isna().all()
    trial = frame.attrs["trial"]
    assert trial["imported"] is True and trial["source"] == "daq import"
    assert trial["spec"]["kp"] == 2.0 and trial["spec"]["period_s"] == 60.0
    assert trial["import"]["log"] == lab_log.name and len(trial["import"]["log_sha256"]) == 64
    ours = tmp_path / "ours.mcap"
    run_trial(TrialSpec(duration_s=0.5), ours)
    assert set(daq.load(ours).attrs["trial"]) <= set(trial)
    row = summary(frame)
    assert row["metric"] == "trajectory" and math.isnan(row["saturation_share"])
    expected = np.abs(frame["yaw_deg"] - frame["reference_yaw_deg"]).mean()
    assert row["yaw_error_deg"] == pytest.approx(expected)


def test_an_imported_step_gives_the_signed_step_error(tmp_path: Path) -> None:
    # Settles 2 degrees short of a -30 degree target on both axes.
    rows = [
        f"{0.1 * i:.2f},{-28.0 if i >= 20 else 0.0},{-31.0 if i >= 20 else 0.0}" for i in range(100)
    ]
    log = write_log(tmp_path / "step_2_1-5.csv", rows)
    step = Step(amplitude_deg=-30.0, on_s=2.0, off_s=9.0, window_start_s=2.0)
    frame = daq.load(import_log(ImportRequest(log, step=step), tmp_path / "step.mcap"))
    row = summary(frame)
    assert row["metric"] == "step"
    assert row["yaw_error_deg"] == pytest.approx(2.0)
    assert row["pitch_error_deg"] == pytest.approx(-1.0)


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        (["0.0,1,2", "0.1,1", "0.2,1,2"], "expected 3 columns"),
        (["0.0,1,2", "0.1,abc,2", "0.2,1,2"], "yaw_deg is not a number"),
        (["0.0,1,2", "0.2,1,2", "0.1,1,2"], "must increase"),
        ([], "no data rows"),
    ],
    ids=["truncated line", "text in a number column", "shuffled time", "empty"],
)
def test_bad_logs_are_refused_and_leave_no_file(
    tmp_path: Path, command_file: Path, rows: list[str], message: str
) -> None:
    log = (
        write_log(tmp_path / "step_2_1-5_bad.csv", rows)
        if rows
        else tmp_path / "step_2_1-5_bad.csv"
    )
    if not rows:
        log.write_text("")
    out = tmp_path / "out" / "bad.mcap"
    with pytest.raises(InputFileError, match=message) as info:
        import_log(ImportRequest(log, commands=command_file), out)
    assert str(log) in str(info.value)
    assert not out.parent.exists() or list(out.parent.iterdir()) == []


def test_gains_must_be_known(tmp_path: Path, command_file: Path) -> None:
    log = write_log(tmp_path / "mystery.csv", ["0,1,2", "0.1,1,2"])
    with pytest.raises(ConfigError, match="--kp and --ki"):
        import_log(ImportRequest(log, commands=command_file), tmp_path / "m.mcap")
    out = import_log(ImportRequest(log, commands=command_file, kp=1.0, ki=0.5), tmp_path / "m.mcap")
    assert daq.load(out).attrs["trial"]["spec"]["kp"] == 1.0


def test_the_import_command(cli, tmp_path: Path, lab_log: Path, command_file: Path) -> None:
    result = cli("import", lab_log, "--commands", command_file, "--out", tmp_path / "runs")
    assert result.code == 0, result.err
    assert (tmp_path / "runs" / f"{lab_log.stem}.mcap").exists()
    step = cli("import", lab_log, "--step-on", "1", "--target", "-30", "--out", tmp_path / "s.mcap")
    assert step.code == 1 and "--step-on, --step-off and --target" in step.err
    both = cli(
        "import",
        lab_log,
        "--commands",
        command_file,
        "--step-on",
        "1",
        "--step-off",
        "2",
        "--target",
        "5",
        "--out",
        tmp_path / "b.mcap",
    )
    assert both.code == 1 and "exactly one" in both.err
    bad = write_log(tmp_path / "step_2_1-5_x.csv", ["0,1,2", "0.1,1"])
    failed = cli("import", bad, "--commands", command_file, "--out", tmp_path / "x.mcap")
    assert failed.code == 1 and f"{bad}:2" in failed.err and "Traceback" not in failed.err
    assert not (tmp_path / "x.mcap").exists()


def test_a_date_in_the_name_is_not_read_as_gains(cli, tmp_path: Path, command_file: Path) -> None:
    log = write_log(
        tmp_path / "trajectory-test-output-run-1-30-09-2021_12-24-55.csv", ["0,1,2", "0.1,1,2"]
    )
    result = cli("import", log, "--commands", command_file, "--out", tmp_path / "d.mcap")
    assert result.code == 1 and "--kp and --ki" in result.err, result.err
    assert not (tmp_path / "d.mcap").exists()


@pytest.mark.parametrize(("kp", "ki"), [(2021.0, 12.24), (2.0, 1e6), (-1.0, 1.5)])
def test_implausible_gains_are_refused(
    tmp_path: Path, command_file: Path, kp: float, ki: float
) -> None:
    log = write_log(tmp_path / "mystery.csv", ["0,1,2", "0.1,1,2"])
    with pytest.raises(ConfigError, match="not a plausible gain"):
        import_log(ImportRequest(log, commands=command_file, kp=kp, ki=ki), tmp_path / "m.mcap")
    assert not (tmp_path / "m.mcap").exists()


def test_a_missing_log_is_no_such_file(cli, tmp_path: Path, command_file: Path) -> None:
    result = cli("import", tmp_path / "nosuch.csv", "--commands", command_file)
    lines = result.err.strip().splitlines()
    assert result.code == 1 and len(lines) == 1, result.err
    assert "nosuch.csv: no such file" in lines[0] and "gains" not in lines[0]
    log = write_log(tmp_path / "step_2_1-5.csv", ["0,1,2", "0.1,1,2"])
    missing = cli("import", log, "--commands", tmp_path / "gone.csv")
    assert missing.code == 1 and "gone.csv: no such file" in missing.err


def test_an_out_with_another_suffix_is_refused(
    cli, tmp_path: Path, lab_log: Path, command_file: Path
) -> None:
    result = cli("import", lab_log, "--commands", command_file, "--out", tmp_path / "out.txt")
    assert result.code == 1 and "--out" in result.err and ".mcap" in result.err, result.err
    assert not (tmp_path / "out.txt").exists()


def test_import_paper_finds_the_logs_through_daq_paper_data(
    cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("DAQ_PAPER_DATA", str(tmp_path / "elsewhere"))
    result = cli("import-paper", "--out", tmp_path / "runs")
    assert result.code == 1 and "elsewhere: has no trajectories/ and steps/" in result.err
    monkeypatch.delenv("DAQ_PAPER_DATA")
    unset = cli("import-paper", "--out", tmp_path / "runs")
    assert unset.code == 1 and "set DAQ_PAPER_DATA" in unset.err, unset.err
