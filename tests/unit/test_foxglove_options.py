"""``daq run --foxglove`` refuses what it cannot do in one clear line, before anything is
recorded. (Serving a trial, and a port in use, are in tests/system/test_foxglove_live.py.)"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.support import CliResult, assert_one_clear_line


def test_without_the_sdk_it_says_what_to_install(
    cli: Callable[..., CliResult], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove: ImportError
    out = tmp_path / "never.mcap"
    result = cli("run", "-d", "1", "--foxglove", "--out", out)
    assert_one_clear_line(result, "--foxglove needs the Foxglove SDK", "daq[foxglove]")
    assert not out.exists()


@pytest.mark.parametrize("port", ["-1", "65536"])
def test_a_port_out_of_range_is_refused(
    cli: Callable[..., CliResult], tmp_path: Path, port: str
) -> None:
    out = tmp_path / "never.mcap"
    result = cli("run", "-d", "1", "--foxglove", "--foxglove-port", port, "--out", out)
    assert_one_clear_line(result, f"--foxglove-port must be from 0 to 65535, got {port}")
    assert not out.exists()


def test_a_port_without_foxglove_is_refused(cli: Callable[..., CliResult], tmp_path: Path) -> None:
    result = cli("run", "-d", "1", "--foxglove-port", "9000", "--out", tmp_path / "x.mcap")
    assert_one_clear_line(result, "--foxglove-port goes with --foxglove")


def test_the_sdk_is_not_imported_unless_asked_for(
    cli: Callable[..., CliResult], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)  # any import of it would fail
    result = cli("run", "-d", "1", "--quiet", "--out", tmp_path / "t.mcap")
    assert result.code == 0, result.err
