"""The BLE driver through bleak's real ``BleakClient`` and ``BleakScanner``, with the
emulated limb as their ``backend=``. These run on real asyncio time; the driver's options
are tested in ``tests/unit/test_ble_driver.py``, the protocol's logic on the virtual clock in
``tests/unit/test_link_driver.py``."""

from __future__ import annotations

import asyncio
import shlex
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from bleak import BleakClient, BleakScanner
from bleak.exc import BleakError

import daq
import daq.emulator.ble as emulated_ble
from daq.cli.links import BLE_BACKEND_ENV, BLE_LINK_ENV
from daq.core.clock import WallClock
from daq.core.errors import DeviceNotFoundError, LinkLostError, ProtocolError
from daq.core.loop import TimingLoop
from daq.core.safety import SafetyMonitor
from daq.drivers.ble import NUS_SERVICE, BleDriver, scan
from daq.drivers.link import LinkSettings
from daq.emulator.ble import EmulatedAir, EmulatedPeripheral
from daq.emulator.faults import Faults
from daq.emulator.firmware import LimbFirmware
from daq.recording.writer import McapRecorder
from daq.trial.spec import TrialSpec, run_trial, trial_info
from tests.support import CliResult


@pytest.fixture
def air() -> EmulatedAir:
    return EmulatedAir(EmulatedPeripheral(LimbFirmware(seed=3)))


@pytest.fixture
def limb(air: EmulatedAir) -> EmulatedPeripheral:
    return next(iter(air.peripherals.values()))


@pytest.fixture
def default_air(monkeypatch: pytest.MonkeyPatch) -> EmulatedAir:
    """``DAQ_BLE_BACKEND=emulator`` (read by the CLI only) with a fresh default air."""
    monkeypatch.setenv(BLE_BACKEND_ENV, "emulator")
    monkeypatch.setattr(emulated_ble, "_DEFAULT_AIRS", {})
    return emulated_ble.default_air()


MARGINS = LinkSettings(link_timeout_s=5.0, hello_timeout_s=2.0, first_sample_timeout_s=5.0)
"""Real time on a shared machine: the limb and the host share this process, and one that is
descheduled for half a second would trip the product's 0.5 s link timeout, which is not
what these tests are about (the timeouts themselves are tested on the virtual clock)."""


def driver_for(air: EmulatedAir, **options: object) -> BleDriver:
    client, scanner = air.backends()
    options.setdefault("name", "daq-limb-emu")
    options.setdefault("settings", MARGINS)
    return BleDriver(client_backend=client, scanner_backend=scanner, **options)  # type: ignore[arg-type]


def run_loop(driver: BleDriver, out: Path, duration: float, **spec_changes: object) -> TimingLoop:
    """A trial of the real loop and recorder around ``driver``, as run_trial builds one."""
    spec = TrialSpec(
        driver="ble",
        driver_options={"name": "daq-limb-emu"},
        duration_s=duration,
        reference="step",
        step_on_s=0.0,
        **spec_changes,  # type: ignore[arg-type]
    )
    controller, reference = spec.make_controller(), spec.make_reference()
    loop = TimingLoop(
        driver,
        controller,
        reference,
        WallClock(),
        spec.loop_settings(),
        SafetyMonitor(spec.safety, spec.loop_settings().period_s),
        [McapRecorder(out)],
    )
    info = trial_info(spec, controller, reference, driver.describe(), "WallClock")
    asyncio.run(loop.run(info))
    return loop


def test_the_backend_plugs_into_bleak(air: EmulatedAir, limb: EmulatedPeripheral) -> None:
    client_backend, scanner_backend = air.backends()

    async def main() -> None:
        device = await BleakScanner.find_device_by_name("daq-limb-emu", backend=scanner_backend)
        assert device is not None and device.address == limb.address
        async with BleakClient(device, backend=client_backend) as client:
            assert client.backend_id == "EmulatedBleakClient" and client.is_connected
            service = client.services.get_service(NUS_SERVICE)
            assert service is not None
            props = {c.uuid[4:8]: c.properties for c in service.characteristics}
            assert props == {"0002": ["write", "write-without-response"], "0003": ["notify"]}
        assert not limb.connected

    asyncio.run(main())


def test_scan_lists_limbs(air: EmulatedAir) -> None:
    air.add(EmulatedPeripheral(address="EE:00:00:00:00:02", name="headphones", advertise_nus=False))
    _, scanner_backend = air.backends()
    limbs = asyncio.run(scan(0.3, scanner_backend=scanner_backend))
    assert [(d.name, d.limb) for d in limbs] == [("daq-limb-emu", True)]
    everything = asyncio.run(scan(0.3, every_device=True, scanner_backend=scanner_backend))
    assert sorted(d.name or "" for d in everything) == ["daq-limb-emu", "headphones"]


def test_daq_scan(cli: Callable[..., CliResult], default_air: EmulatedAir) -> None:
    result = cli("scan", "--timeout", "0.3")
    assert result.code == 0, result.err
    assert "EE:00:00:00:DA:01" in result.out and "daq-limb-emu" in result.out


def test_a_trial_by_name_through_run_trial(default_air: EmulatedAir, tmp_path: Path) -> None:
    limb = default_air.find(emulated_ble.DEFAULT_ADDRESS)
    assert limb is not None
    spec = TrialSpec(
        driver="ble",
        driver_options={"name": "daq-limb-emu", "backend": "emulator"},
        duration_s=1.0,
    )
    run_trial(spec, tmp_path / "ble.mcap")
    frame = daq.load(tmp_path / "ble.mcap")
    outcome = frame.attrs["outcome"]
    assert outcome["exit_status"] == "success"
    assert len(frame) + int(outcome["overruns"]) == 100
    assert frame.attrs["trial"]["driver"]["transport"]["backend"] == "EmulatedBleakClient"
    # Every command went as a write without response; every frame was one notification.
    assert limb.writes and all(not response for _, response in limb.writes)
    assert all(size <= 20 for size, _ in limb.writes)
    assert len(limb.notifications) == limb.firmware.stats.tx_frames
    assert max(limb.notifications) == 20  # a TELEMETRY frame fills the payload exactly
    assert limb.firmware.stats.stops == 1 and not limb.firmware.applied.any()
    assert not limb.connected
    stats = next(e["message"] for e in frame.attrs["events"] if e["kind"] == "link-stats")
    assert "bad_frames=0 " in stats and "notifications_dropped=0" in stats


def test_a_trial_by_address_from_the_cli(
    cli: Callable[..., CliResult], default_air: EmulatedAir, tmp_path: Path
) -> None:
    out = tmp_path / "a.mcap"
    address = emulated_ble.DEFAULT_ADDRESS.lower()  # addresses match whatever their case
    result = cli("run", "--driver", "ble", "--address", address, "-d", "0.5", "-q", "--out", out)
    assert result.code == 0, result.err
    assert daq.load(out).attrs["outcome"]["exit_status"] == "success"


def test_the_disconnect_callback_ends_the_trial_safely(
    air: EmulatedAir, limb: EmulatedPeripheral, tmp_path: Path
) -> None:
    driver = driver_for(air)
    original = limb.firmware.advance
    at_drop: list[np.ndarray] = []

    def advance(now: float) -> list[bytes]:
        if limb.firmware.stats.kinds.get("PWM", 0) >= 30 and limb.firmware.applied.any():
            limb.drop_link()  # out of range, mid-trial, with the coils driven
            at_drop.append(limb.firmware.applied.copy())
        return original(now)

    limb.firmware.advance = advance  # type: ignore[method-assign]
    loop = run_loop(driver, tmp_path / "drop.mcap", duration=30.0)
    assert loop.outcome is not None and loop.outcome.exit_status == "link-lost"
    assert "disconnected (BLE link lost)" in loop.outcome.reason
    frame = daq.load(tmp_path / "drop.mcap")
    assert frame.attrs["complete"] is True
    assert frame.attrs["outcome"]["exit_status"] == "link-lost"
    assert 25 <= len(frame) < 200
    assert driver.last_command is not None and not driver.last_command.any()
    # The firmware switched off the moment the link dropped; no watchdog needed.
    assert len(at_drop) == 1 and not at_drop[0].any()
    assert not limb.firmware.applied.any()


def test_a_write_that_finds_the_link_gone_is_a_disconnect(
    air: EmulatedAir, limb: EmulatedPeripheral
) -> None:
    """The link drops and a write fails before the disconnect callback has run: the same
    loss, said the same way (this raced under load)."""

    async def main() -> None:
        driver = driver_for(air)
        await driver.connect()
        limb.drop_link()  # the callback is scheduled on the event loop, not yet run
        with pytest.raises(LinkLostError, match=r"disconnected \(BLE link lost\)"):
            await driver.send(np.array([0.1, 0.1]))
        await driver.close()

    asyncio.run(main())


def test_a_slow_link_is_late_and_the_overrun_policy_holds(
    air: EmulatedAir, limb: EmulatedPeripheral, tmp_path: Path
) -> None:
    limb.write_delay_s = 0.025  # each command takes 2.5 periods to go out
    loop = run_loop(driver_for(air), tmp_path / "slow.mcap", duration=1.0)
    outcome = loop.outcome
    assert outcome is not None and outcome.exit_status == "success"
    assert outcome.overruns > 0
    frame = daq.load(tmp_path / "slow.mcap")
    ticks = frame["tick"].to_numpy()
    assert len(frame) + outcome.overruns == 100  # skipped, never run in a burst
    assert int(np.sum(np.diff(ticks) - 1)) + int(ticks[0]) + (99 - int(ticks[-1])) == (
        outcome.overruns
    )
    # Each write sleeps 25 ms, 2.5 periods: the loop falls 1.5 periods behind at least, and
    # the outcome says so (the recorded ticks are the ones it skipped to, less late).
    assert outcome.max_lateness_s >= 0.015
    assert any(e["kind"] == "overrun" for e in frame.attrs["events"])


def test_a_stack_error_on_write_is_our_error(air: EmulatedAir, limb: EmulatedPeripheral) -> None:
    async def main() -> None:
        driver = driver_for(air)
        await driver.connect()
        limb.fail_writes_with = BleakError("org.bluez.Error.Failed")
        with pytest.raises(LinkLostError, match="write failed") as caught:
            await driver.send(np.array([0.1, 0.1]))
        assert isinstance(caught.value.__cause__, BleakError)
        limb.fail_writes_with = None
        await driver.close()

    asyncio.run(main())


def test_frames_split_across_small_payloads(tmp_path: Path) -> None:
    limb = EmulatedPeripheral(LimbFirmware(), mtu=12)  # 9-byte writes and notifications
    air = EmulatedAir(limb)
    loop = run_loop(driver_for(air), tmp_path / "small.mcap", duration=0.5)
    assert loop.outcome is not None and loop.outcome.exit_status == "success"
    assert max(size for size, _ in limb.writes) == 9 and max(limb.notifications) == 9
    assert len(limb.notifications) > limb.firmware.stats.tx_frames
    assert limb.firmware.stats.rx_bad_frames == 0


def test_a_missing_device(air: EmulatedAir) -> None:
    driver = driver_for(air, name="someone-else", scan_timeout_s=0.3)
    with pytest.raises(DeviceNotFoundError, match=r"'someone-else' not found within 0\.3 s"):
        asyncio.run(driver.connect())
    by_address = driver_for(air, name=None, address="EE:00:00:00:00:99", scan_timeout_s=0.3)
    with pytest.raises(DeviceNotFoundError, match="daq scan"):
        asyncio.run(by_address.connect())


def test_a_limb_with_another_protocol_version(air: EmulatedAir) -> None:
    air.add(
        EmulatedPeripheral(
            LimbFirmware(faults=Faults(protocol_version=7)), address="EE:07", name="new-limb"
        )
    )
    with pytest.raises(ProtocolError, match="version 7; this daq speaks version 1"):
        asyncio.run(driver_for(air, name="new-limb").connect())
    peripheral = air.find("EE:07")
    assert peripheral is not None and not peripheral.connected  # released after the refusal


def test_a_device_without_the_uart_service(air: EmulatedAir) -> None:
    air.add(EmulatedPeripheral(address="EE:08", name="not-a-limb", has_nus=False))
    with pytest.raises(ProtocolError, match="no Nordic UART Service"):
        asyncio.run(driver_for(air, name="not-a-limb").connect())


def test_cli_wrong_version_is_one_clear_line(
    cli: Callable[..., CliResult], default_air: EmulatedAir, tmp_path: Path
) -> None:
    limb = default_air.find(emulated_ble.DEFAULT_ADDRESS)
    assert limb is not None
    limb.firmware.faults.protocol_version = 2
    result = cli("run", "--driver", "ble", "--name", "daq-limb-emu", "-q", "--out", tmp_path)
    assert result.code == 1
    lines = [line for line in result.err.splitlines() if line.strip()]
    assert len(lines) == 1 and "speaks link protocol version 2" in lines[0]
    assert "Traceback" not in result.err


def test_daq_scan_connects_for_the_negotiated_link(
    cli: Callable[..., CliResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(emulated_ble, "_DEFAULT_AIRS", {})
    monkeypatch.setenv(BLE_BACKEND_ENV, "emulator")
    monkeypatch.setenv(BLE_LINK_ENV, "interval_ms=30,central_mtu=185")
    result = cli("scan", "--timeout", "0.3", "--connect")
    assert result.code == 0, result.err
    header, row = result.out.splitlines()
    assert header.split() == ["address", "rssi", "limb", "mtu", "interval", "name"]
    assert row.split() == ["EE:00:00:00:DA:01", "-55", "yes", "185", "30", "ms", "daq-limb-emu"]


def test_daq_run_over_the_link_that_daq_emulate_ble_sets(
    cli: Callable[..., CliResult], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setattr(emulated_ble, "_DEFAULT_AIRS", {})
    printed = cli("emulate", "--ble", "--interval-ms", "30", "--mtu", "185")
    assert printed.code == 0, printed.err
    for assignment in shlex.split(printed.out.removeprefix("export ")):
        name, _, value = assignment.partition("=")
        monkeypatch.setenv(name, value)
    out = tmp_path / "a.mcap"
    result = cli("-v", "run", "--driver", "ble", "--name", "daq-limb-emu", "-d", "1", "--out", out)
    assert result.code == 0, result.err
    assert (
        "connected to BLE device EE:00:00:00:DA:01 (daq-limb-emu): ATT MTU 185 (182-byte "
        "payloads), connection interval 30 ms" in " ".join(result.err.split())
    )
    frame = daq.load(out)
    assert frame.attrs["trial"]["spec"]["driver_options"]["emulated_link"].startswith(
        "interval_ms=30,"
    )
    transport = frame.attrs["trial"]["driver"]["transport"]
    assert (transport["att_mtu"], transport["connection_interval_ms"]) == (185, 30.0)
    device = next(e["message"] for e in frame.attrs["events"] if e["kind"] == "device")
    assert device.endswith("ATT MTU 185 (182-byte payloads), connection interval 30 ms")
