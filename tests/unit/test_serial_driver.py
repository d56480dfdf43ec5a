"""The serial driver's options and the ways a port can be wrong that need no port open; the
trials on real pseudo-terminals are in ``tests/system/test_serial_driver.py``, the
protocol's logic on the virtual clock in ``test_link_driver.py``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from daq.core.clock import WallClock
from daq.core.errors import (
    ConfigError,
    SafetyError,
)
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.drivers import make_driver
from tests.support import CliResult, assert_one_clear_line, run_cli


def test_factory_checks_options_without_touching_the_port() -> None:
    driver = make_driver("serial", WallClock(), {"port": "/dev/definitely-not-here"})
    assert driver.describe()["transport"]["port"] == "/dev/definitely-not-here"
    with pytest.raises(ConfigError, match="needs --port"):
        make_driver("serial", WallClock(), {})
    with pytest.raises(ConfigError, match="baud rate"):
        make_driver("serial", WallClock(), {"port": "/dev/x", "baudrate": -9600})
    with pytest.raises(ConfigError, match="does not take option 'address'"):
        make_driver("serial", WallClock(), {"port": "/dev/x", "address": "AA"})


# -- what the user sees ---------------------------------------------------------------------


def test_cli_absent_port(cli: Callable[..., CliResult], tmp_path: Path) -> None:
    result = run_cli(cli, tmp_path, "--port", str(tmp_path / "ttyNOPE"))
    assert_one_clear_line(result, "does not exist", "ttyNOPE")


def test_cli_not_a_serial_device(cli: Callable[..., CliResult], tmp_path: Path) -> None:
    plain = tmp_path / "plain.txt"
    plain.write_text("not a tty")
    assert_one_clear_line(run_cli(cli, tmp_path, "--port", str(plain)), "cannot open serial port")


def test_cli_dry_run_does_no_io(cli: Callable[..., CliResult], tmp_path: Path) -> None:
    result = cli("run", "--driver", "serial", "--port", "/dev/nope", "--dry-run", "--out", tmp_path)
    assert result.code == 0, result.err
    assert list(tmp_path.iterdir()) == []


def test_a_non_finite_command_never_reaches_the_link() -> None:
    monitor = SafetyMonitor(SafetyLimits(), 0.01)
    with pytest.raises(SafetyError, match="non-finite command"):
        monitor.limit(np.array([float("nan"), 0.0]), 0.0)
    with pytest.raises(SafetyError, match="non-finite command"):
        monitor.limit(np.array([0.0, float("inf")]), 0.0)
