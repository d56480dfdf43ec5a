"""Every CSV reader takes the same files: an optional header, angles in range."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from daq.core.csvfile import read_numeric_csv
from daq.core.errors import InputFileError
from daq.core.references import HeldCommands, make_reference
from daq.trial.importer import ImportRequest, import_log
from tests.support import CliResult

ROWS = ["0.0,0,0", "0.2,10,-5", "0.4,20,-10"]


@pytest.mark.parametrize(
    "header",
    ["time_s,yaw_deg,pitch_deg", "time,yaw,pitch", "host_time_s,yaw_deg,pitch_deg", "T, Y, P"],
)
def test_any_text_header_is_accepted(tmp_path: Path, header: str) -> None:
    path = tmp_path / "c.csv"
    path.write_text("\n".join([header, *ROWS]) + "\n")
    table = read_numeric_csv(path, ("time_s", "yaw_deg", "pitch_deg"))
    np.testing.assert_array_equal(table[:, 1], [0, 10, 20])


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        (["time_s,yaw_deg", *ROWS], "the header has 2 columns, expected 3"),
        ([*ROWS[:2], "time_s,yaw_deg,pitch_deg", ROWS[2]], "time_s is not a number"),
        (["time_s,yaw_deg,pitch_deg", "time_s,yaw_deg,pitch_deg", *ROWS], "not a number"),
        (["time_s,10,pitch", *ROWS], "c.csv:1: time_s is not a number"),
    ],
)
def test_a_header_anywhere_else_or_malformed_is_refused(
    tmp_path: Path, lines: list[str], message: str
) -> None:
    path = tmp_path / "c.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match=message):
        read_numeric_csv(path, ("time_s", "yaw_deg", "pitch_deg"))


def test_the_same_header_works_for_run_import_and_model_check(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    header = "time,yaw,pitch"
    commands = tmp_path / "cmd.csv"
    commands.write_text("\n".join([header, *ROWS]) + "\n")
    log = tmp_path / "step_2_1-5.csv"
    log.write_text("\n".join([header, *(f"{0.1 * i:.1f},1,2" for i in range(30))]) + "\n")
    inputs = tmp_path / "u.csv"
    inputs.write_text("time,u1,u2\n" + "\n".join(f"{0.1 * i:.1f},0.1,0" for i in range(40)) + "\n")
    outputs = tmp_path / "y.csv"
    outputs.write_text(
        "t,yaw,pitch\n" + "\n".join(f"{0.1 * i:.1f},{i},{-i}" for i in range(40)) + "\n"
    )

    run = cli("run", "-t", commands, "-d", "1", "--out", tmp_path / "r.mcap", "-q")
    assert run.code == 0, run.err
    imported = cli("import", log, "--commands", commands, "--out", tmp_path / "i.mcap")
    assert imported.code == 0, imported.err
    checked = cli("model", "check", "--inputs", inputs, "--outputs", outputs, "-f", "json")
    assert checked.code == 0, checked.err


@pytest.mark.parametrize("angle", ["500", "-180.5", "1e6"])
def test_command_angles_are_range_checked(tmp_path: Path, angle: str) -> None:
    path = tmp_path / "c.csv"
    path.write_text(f"0.0,0,0\n0.2,{angle},0\n")
    with pytest.raises(
        InputFileError, match=re.escape(f"c.csv:2: yaw_deg {float(angle):g} is beyond ±180")
    ):
        HeldCommands.from_csv(path)
    with pytest.raises(InputFileError, match="beyond ±180"):
        make_reference(str(path))
    log = tmp_path / "step_2_1-5.csv"
    log.write_text("0,1,2\n0.1,1,2\n")
    with pytest.raises(InputFileError, match="beyond ±180"):
        import_log(ImportRequest(log, commands=path), tmp_path / "i.mcap")
    assert not (tmp_path / "i.mcap").exists()
    assert (
        HeldCommands.from_csv(_write(tmp_path / "ok.csv", "0,180,-180\n")).values_deg[0, 0] == 180
    )


def test_a_run_with_an_out_of_range_command_file_is_one_line(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    path = _write(tmp_path / "c.csv", "0.0,0,0\n0.2,500,0\n")
    result = cli("run", "-t", path, "--out", tmp_path / "out")
    assert result.code == 1 and result.err.count("\n") == 1, result.err
    assert "c.csv:2: yaw_deg 500 is beyond ±180" in result.err
    assert not (tmp_path / "out").exists()


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path
