"""The BLE driver's options and the CLI's ``DAQ_BLE_BACKEND``, without a connection. The
trials through bleak's real ``BleakClient`` and ``BleakScanner`` run on real asyncio time, in
``tests/system/test_ble_driver.py``; the protocol's logic is tested on the virtual clock in
``test_link_driver.py``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from daq.cli.links import BLE_BACKEND_ENV, BLE_LINK_ENV
from daq.core.clock import WallClock
from daq.core.errors import ConfigError
from daq.drivers import make_driver
from daq.drivers.link import LinkSettings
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


def test_emulate_ble_prints_the_links_environment(cli: Callable[..., CliResult]) -> None:
    result = cli("emulate", "--ble", "--interval-ms", "30", "--loss-rate", "0.02", "--seed", "4")
    assert result.code == 0, result.err
    assert result.out.strip() == (
        "export DAQ_BLE_BACKEND=emulator DAQ_BLE_EMULATED_LINK=interval_ms=30,"
        "peripheral_latency=0,supervision_timeout_ms=4000,central_mtu=247,data_length=251,"
        "packets_per_event=6,loss_rate=0.02,seed=4"
    )
    assert "connection interval 30 ms" in result.err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ("--interval-ms", "8"),
            "error: the connection interval must be 7.5 to 4000 ms in steps of 1.25 ms, got 8",
        ),
        (
            ("--interval-ms", "50", "--supervision-timeout-ms", "100"),
            "error: the supervision timeout (100 ms) must exceed 2 × (1 + peripheral latency) "
            "× interval = 100 ms",
        ),
        (
            ("--drop-rate", "0.1"),
            "error: --ble takes the link's settings and --seed only: --plant, --link and the "
            "faults are the pty emulator's",
        ),
    ],
)
def test_emulate_ble_refuses_bad_settings(
    cli: Callable[..., CliResult], args: tuple[str, ...], message: str
) -> None:
    result = cli("emulate", "--ble", *args)
    lines = [line for line in result.err.splitlines() if line.strip()]
    assert result.code == 1 and lines == [message] and result.out == ""


def test_the_emulated_links_environment_is_checked_at_the_edge(
    cli: Callable[..., CliResult], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv(BLE_LINK_ENV, "interval_ms=30")
    alone = cli("run", "--driver", "ble", "--name", "x", "--dry-run", "--out", tmp_path)
    assert alone.code == 1
    assert alone.err.strip() == (
        "error: DAQ_BLE_EMULATED_LINK sets the emulated link: it needs DAQ_BLE_BACKEND=emulator"
    )
    monkeypatch.setenv(BLE_BACKEND_ENV, "emulator")
    assert cli("run", "--driver", "ble", "--name", "x", "--dry-run", "--out", tmp_path).code == 0
    monkeypatch.setenv(BLE_LINK_ENV, "interval_ms=3")
    bad = cli("run", "--driver", "ble", "--name", "x", "--dry-run", "--out", tmp_path)
    assert bad.code == 1 and bad.err.strip().startswith("error: the connection interval must")
    with pytest.raises(ConfigError, match="need the emulator backend"):
        make_driver("ble", WallClock(), {"name": "x", "emulated_link": "interval_ms=30"})
    driver = make_driver(
        "ble", WallClock(), {"name": "x", "backend": "emulator", "emulated_link": "interval_ms=30"}
    )
    assert driver.describe()["transport"]["backend"] == "EmulatedBleakClient"


def test_emulate_on_a_pty_refuses_the_ble_links_settings(cli: Callable[..., CliResult]) -> None:
    result = cli("emulate", "--interval-ms", "30")
    lines = [line for line in result.err.splitlines() if line.strip()]
    assert result.code == 1
    assert lines == ["error: the BLE link's settings (--interval-ms, …) need --ble"]
