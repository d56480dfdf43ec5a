"""The BLE driver's options and the CLI's ``DAQ_BLE_BACKEND``, without a connection. The
trials through bleak's real ``BleakClient`` and ``BleakScanner`` run on real asyncio time, in
``tests/system/test_ble_driver.py``; the protocol's logic is tested on the virtual clock in
``test_link_driver.py``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from daq.cli.links import BLE_BACKEND_ENV
from daq.clock import WallClock
from daq.drivers import make_driver
from daq.drivers.link import LinkSettings
from daq.errors import ConfigError
from tests.support import CliResult


def test_factory_options(monkeypatch: pytest.MonkeyPatch) -> None:
    driver = make_driver("ble", WallClock(), {"address": "AA:BB:CC:DD:EE:FF"})
    assert driver.describe()["transport"]["backend"] == "platform"
    emulated = make_driver("ble", WallClock(), {"name": "limb", "backend": "emulator"})
    assert emulated.describe()["transport"]["backend"] == "EmulatedBleakClient"
    with pytest.raises(ConfigError, match="exactly one of --address and --name"):
        make_driver("ble", WallClock(), {"address": "AA", "name": "limb"})
    with pytest.raises(ConfigError, match="exactly one"):
        make_driver("ble", WallClock(), {})
    with pytest.raises(ConfigError, match="unknown BLE backend 'warp'; choose one of: platform"):
        make_driver("ble", WallClock(), {"name": "limb", "backend": "warp"})


def test_the_driver_never_reads_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """The backend is injected (an option, or the classes); DAQ_BLE_BACKEND is the CLI's."""
    monkeypatch.setenv(BLE_BACKEND_ENV, "emulator")
    driver = make_driver("ble", WallClock(), {"name": "daq-limb-emu"})
    assert driver.describe()["transport"]["backend"] == "platform"


def test_cli_maps_the_environment_at_its_edge(
    cli: Callable[..., CliResult], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv(BLE_BACKEND_ENV, "warp")
    for args in (("scan", "--timeout", "0.1"), ("run", "--driver", "ble", "--name", "x")):
        result = cli(*args, "--out", tmp_path) if args[0] == "run" else cli(*args)
        lines = [line for line in result.err.splitlines() if line.strip()]
        assert result.code == 1 and len(lines) == 1, result.err
        assert lines[0] == (
            "error: DAQ_BLE_BACKEND must be one of platform, emulator or unset, got 'warp'"
        )
    monkeypatch.setenv(BLE_BACKEND_ENV, "emulator")
    dry = cli("run", "--driver", "ble", "--name", "x", "--dry-run", "--out", tmp_path)
    assert dry.code == 0, dry.err
    # Another driver is not given the BLE option, whatever the environment says.
    assert cli("run", "--dry-run", "--out", tmp_path).code == 0


def test_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="watchdog_ms"):
        LinkSettings(watchdog_ms=5)
