"""The host's side of the link (``daq.drivers.link``) against the emulated firmware in memory,
on the virtual clock: the whole protocol, deterministic under any load, no pty and no thread.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import daq
from daq.core.clock import VirtualClock
from daq.core.errors import DeviceNotFoundError, DriverError, LinkLostError, ProtocolError
from daq.core.loop import TimingLoop
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.drivers import make_driver
from daq.drivers.ble import BleDriver
from daq.drivers.link import LinkDriver, LinkSettings
from daq.drivers.serial import SerialDriver
from daq.emulator.control import paper_controller
from daq.emulator.faults import Faults
from daq.emulator.firmware import LimbFirmware
from daq.emulator.memory import MemoryTransport
from daq.link.framing import FrameDecoder
from daq.link.messages import Config, MsgType
from daq.recording.writer import McapRecorder
from daq.trial.spec import TrialSpec, run_trial, trial_info


def memory_limb(
    faults: Faults | None = None,
    *,
    seed: int = 0,
    settings: LinkSettings | None = None,
    controller: bool = False,
) -> tuple[LinkDriver, LimbFirmware, MemoryTransport, VirtualClock]:
    clock = VirtualClock()
    firmware = LimbFirmware(
        seed=seed, faults=faults, controller=paper_controller if controller else None
    )
    transport = MemoryTransport(firmware, clock)
    return LinkDriver(transport, settings, clock=clock), firmware, transport, clock


def run_loop(
    driver: LinkDriver, clock: VirtualClock, out: Path, duration: float, **spec: Any
) -> TimingLoop:
    """A trial of the real loop and MCAP recorder around ``driver``, on the virtual clock."""
    settings = TrialSpec(duration_s=duration, reference="step", step_on_s=0.0, **spec)
    controller, reference = settings.make_controller(), settings.make_reference()
    loop = TimingLoop(
        driver,
        controller,
        reference,
        clock,
        settings.loop_settings(),
        SafetyMonitor(settings.safety, settings.loop_settings().period_s),
        [McapRecorder(out)],
    )
    info = trial_info(settings, controller, reference, driver.describe(), "VirtualClock")
    asyncio.run(loop.run(info))
    return loop


def events(path: Path) -> list[tuple[str, str]]:
    return [(e["kind"], e["message"]) for e in daq.load(path).attrs["events"]]


def link_stat(path: Path, name: str) -> int:
    line = next(message for kind, message in events(path) if kind == "link-stats")
    return int(line.split(f"{name}=")[1].split()[0])


def test_a_trial_over_the_in_memory_limb(tmp_path: Path) -> None:
    driver, firmware, _, clock = memory_limb()
    loop = run_loop(driver, clock, tmp_path / "t.mcap", duration=2.0)
    outcome = loop.outcome
    assert outcome is not None and outcome.exit_status == "success"
    # On the virtual clock no tick is ever late: all 200 run, none skipped.
    assert (outcome.ticks, outcome.overruns, outcome.max_lateness_s) == (200, 0, 0.0)
    frame = daq.load(tmp_path / "t.mcap")
    assert len(frame) == 200 and frame["sensor_sequence"].is_monotonic_increasing
    assert frame["yaw_deg"].abs().max() > 1.0  # the limb moved: the commands reached it
    assert firmware.stats.kinds["PWM"] >= 201 and firmware.stats.stops == 1
    assert not firmware.applied.any() and not firmware.session
    assert link_stat(tmp_path / "t.mcap", "bad_frames") == 0
    assert link_stat(tmp_path / "t.mcap", "lost_frames") == 0
    assert frame.attrs["trial"]["driver"]["transport"]["kind"] == "memory"
    assert ("actuators", "the limb acknowledged STOP: PWM off") in events(tmp_path / "t.mcap")


def test_the_same_trial_twice_is_the_same_recording(tmp_path: Path) -> None:
    frames = []
    for name in ("a", "b"):
        driver, _, _, clock = memory_limb(Faults(corrupt_rate=0.05, seed=2), seed=7)
        run_loop(driver, clock, tmp_path / f"{name}.mcap", duration=1.0)
        frames.append(daq.load(tmp_path / f"{name}.mcap"))
    columns = ["yaw_deg", "pitch_deg", "sensor_time_s", "sensor_sequence", "u1", "u2"]
    assert frames[0][columns].equals(frames[1][columns])


def test_corrupted_and_garbage_bytes_are_counted_and_recorded(tmp_path: Path) -> None:
    driver, firmware, _, clock = memory_limb(Faults(corrupt_rate=0.05, garbage_every_s=0.2, seed=5))
    out = tmp_path / "t.mcap"
    run_loop(driver, clock, out, duration=1.5)
    assert daq.load(out).attrs["outcome"]["exit_status"] == "success"
    bad_events = [message for kind, message in events(out) if kind == "frame"]
    counted = link_stat(out, "bad_frames")
    assert counted > 0 and len(bad_events) == counted
    assert all(message.startswith("bad frame (") for message in bad_events)
    assert firmware.stats.corrupted >= 1 and firmware.stats.garbage_bursts >= 5
    assert counted >= firmware.stats.corrupted


# -- the clock reaches the link ------------------------------------------------------------


def test_the_factory_hands_the_trials_clock_to_every_link_driver() -> None:
    clock = VirtualClock()
    serial_driver = make_driver("serial", clock, {"port": "/dev/nope"})
    assert isinstance(serial_driver, SerialDriver)
    assert serial_driver.clock is clock and serial_driver.transport.clock is clock  # type: ignore[attr-defined]
    ble_driver = make_driver("ble", clock, {"name": "limb"})
    assert isinstance(ble_driver, BleDriver) and ble_driver.clock is clock


def test_the_handshake_waits_on_the_trials_clock() -> None:
    driver, firmware, _, clock = memory_limb(
        Faults(mute_after_s=0.0), settings=LinkSettings(hello_attempts=3, hello_timeout_s=0.5)
    )
    with pytest.raises(DeviceNotFoundError, match=r"3 HELLOs in 1\.5 s got no reply"):
        asyncio.run(driver.connect())
    # Exactly three HELLOs, 0.5 s of the virtual clock apart: no wall time was involved.
    assert firmware.stats.kinds["HELLO"] == 3
    assert clock.now() == pytest.approx(1.5, abs=0.003)


def test_silence_is_measured_on_the_trials_clock() -> None:
    driver, firmware, _, clock = memory_limb(settings=LinkSettings(link_timeout_s=0.5))

    async def main() -> None:
        await driver.connect()
        firmware.faults.mute_after_s = 0.0  # the radio hangs; the link stays open
        await driver.read()
        clock.advance(0.45)
        await driver.read()  # 0.45 s of silence: still a link
        clock.advance(0.1)
        with pytest.raises(LinkLostError, match=r"no frame from the limb for 0\.5\d s"):
            await driver.read()
        await driver.close()

    asyncio.run(main())


class DropsConfig:
    """The firmware, with the first ``n`` CONFIG frames from the host lost on the way."""

    def __init__(self, firmware: LimbFirmware, n: int) -> None:
        self.firmware, self.n = firmware, n
        self._decoder = FrameDecoder("host")
        self.dropped = 0

    def receive(self, data: bytes, now: float) -> None:
        frames = self._decoder.feed(data)
        if any(isinstance(f.message, Config) for f in frames) and self.dropped < self.n:
            self.dropped += 1
            return
        self.firmware.receive(data, now)

    def advance(self, now: float) -> list[bytes]:
        return self.firmware.advance(now)


def test_one_lost_config_frame_does_not_fail_the_connect() -> None:
    clock = VirtualClock()
    firmware = LimbFirmware()
    device = DropsConfig(firmware, n=1)
    driver = LinkDriver(MemoryTransport(device, clock), clock=clock)

    async def main() -> None:
        await driver.connect()
        assert firmware.watchdog_ms == 250  # the second CONFIG arrived and was applied
        await driver.close()

    asyncio.run(main())
    assert device.dropped == 1 and firmware.stats.kinds["CONFIG"] == 1


def test_a_limb_that_never_acknowledges_config() -> None:
    clock = VirtualClock()
    device = DropsConfig(LimbFirmware(), n=99)
    driver = LinkDriver(MemoryTransport(device, clock), clock=clock)
    with pytest.raises(DriverError, match=r"watchdog setting: 3 CONFIGs in 1\.5 s got no answer"):
        asyncio.run(driver.connect())
    assert device.dropped == 3


# -- how a trial ends ------------------------------------------------------------------------


def test_a_mute_limb_still_gets_its_final_zero_and_stop(tmp_path: Path) -> None:
    """No frame for 0.5 s ends the trial, but the host still reaches the limb: zero, STOP."""
    driver, firmware, _, clock = memory_limb(Faults(mute_after_s=1.0))
    out = tmp_path / "mute.mcap"
    loop = run_loop(driver, clock, out, duration=10.0)
    outcome = loop.outcome
    assert outcome is not None and outcome.exit_status == "link-lost"
    assert "no frame from the limb" in outcome.reason
    assert 140 <= outcome.ticks <= 160  # muted 1 s after connecting, lost 0.5 s later
    messages = [message for _, message in events(out)]
    assert not any("could not send the final zero command" in m for m in messages)
    assert "commanded off" in messages
    assert any("sent the zero command and STOP anyway" in m for m in messages)
    assert any("did not acknowledge STOP" in m for m in messages)  # it is mute, after all
    # The limb heard both: the coils went off by command, not by its watchdog.
    assert firmware.stats.stops == 1 and not firmware.session
    assert not firmware.applied.any() and firmware.stats.watchdog_trips == 0


def test_a_cut_cable_leaves_the_coils_to_the_watchdog(tmp_path: Path) -> None:
    driver, firmware, transport, clock = memory_limb()
    original = firmware.advance

    def advance(now: float) -> list[bytes]:
        if firmware.stats.kinds.get("PWM", 0) == 50:
            transport.cut()
        return original(now)

    firmware.advance = advance  # type: ignore[method-assign]
    out = tmp_path / "cut.mcap"
    loop = run_loop(driver, clock, out, duration=10.0)
    assert loop.outcome is not None and loop.outcome.exit_status == "link-lost"
    assert "the cable was pulled" in loop.outcome.reason
    messages = [message for _, message in events(out)]
    assert any("could not send the final zero command" in m for m in messages)
    assert any("link down at close" in m for m in messages)
    assert firmware.applied.any() and firmware.stats.stops == 0  # nothing reached it
    firmware.advance_time(transport.now() + 0.3)  # the limb lives on: 300 ms later
    assert not firmware.applied.any() and firmware.stats.watchdog_trips == 1


def test_a_limb_that_reboots_mid_trial_is_a_lost_link(tmp_path: Path) -> None:
    driver, firmware, _, clock = memory_limb()
    original = firmware.advance

    def advance(now: float) -> list[bytes]:
        if firmware.stats.kinds.get("PWM", 0) == 50 and firmware.session:
            firmware.disconnected(now)  # a reset: PWM off, no session, no telemetry
        return original(now)

    firmware.advance = advance  # type: ignore[method-assign]
    out = tmp_path / "reboot.mcap"
    run_loop(driver, clock, out, duration=10.0)
    frame = daq.load(out)
    assert frame.attrs["outcome"]["exit_status"] == "link-lost"
    assert "the limb has left the session" in frame.attrs["outcome"]["reason"]
    assert 50 <= len(frame) <= 52 and not firmware.applied.any()
    assert firmware.stats.sessions == 1  # never silently re-established
    assert any("refused STOP (NOT_IN_SESSION)" in message for _, message in events(out))


def test_a_non_zero_command_never_goes_out_on_a_lost_link() -> None:
    driver, firmware, _, clock = memory_limb()

    async def main() -> None:
        await driver.connect()
        firmware.faults.mute_after_s = 0.0
        clock.advance(1.0)
        with pytest.raises(LinkLostError):
            await driver.read()
        before = firmware.stats.kinds.get("PWM", 0)
        with pytest.raises(LinkLostError):
            await driver.send(np.array([0.5, 0.0]))
        assert firmware.stats.kinds.get("PWM", 0) == before
        await driver.send(np.zeros(2))  # a zero is always tried
        assert firmware.stats.kinds["PWM"] == before + 1
        await driver.close()

    asyncio.run(main())


# -- safety over the link --------------------------------------------------------------------


def test_safety_abort_on_a_frozen_sensor(tmp_path: Path) -> None:
    driver, firmware, _, clock = memory_limb(Faults(freeze_after_s=0.0))
    out = tmp_path / "frozen.mcap"
    run_loop(driver, clock, out, duration=10.0, safety=SafetyLimits(stall_s=0.5))
    outcome = daq.load(out).attrs["outcome"]
    assert outcome["exit_status"] == "abort" and "sensor stalled" in outcome["reason"]
    assert firmware.stats.stops == 1 and not firmware.applied.any()


def test_safety_abort_on_a_sensor_fault(tmp_path: Path) -> None:
    driver, firmware, _, clock = memory_limb(Faults(sensor_fault_after_s=1.0))
    out = tmp_path / "fault.mcap"
    run_loop(driver, clock, out, duration=10.0)
    frame = daq.load(out)
    assert frame.attrs["outcome"]["exit_status"] == "abort"
    assert "sensor fault: yaw reading is nan" in frame.attrs["outcome"]["reason"]
    assert 95 <= len(frame) <= 105  # one second after the connection
    assert not firmware.applied.any()


def test_safety_abort_when_the_sensor_stops_but_the_link_lives(tmp_path: Path) -> None:
    driver, _, _, clock = memory_limb(Faults(sensor_stop_after_s=0.5))
    out = tmp_path / "stop.mcap"
    run_loop(driver, clock, out, duration=10.0, safety=SafetyLimits(silence_s=0.3))
    outcome = daq.load(out).attrs["outcome"]
    assert outcome["exit_status"] == "abort" and "sensor silent" in outcome["reason"]
    assert link_stat(out, "stale_telemetry") > 0


def test_firmware_side_control_through_the_driver() -> None:
    plain, _, _, _ = memory_limb()
    driver, firmware, _, clock = memory_limb(controller=True)

    async def main() -> None:
        await plain.connect()
        with pytest.raises(ProtocolError, match="no firmware controller"):
            await plain.send_reference(10.0, 0.0)
        await plain.close()
        await driver.connect()
        for _ in range(20):  # streamed references, as the paper's host did at 10 Hz
            await driver.send_reference(20.0, -10.0)
            await driver.read()
            await clock.sleep_until(clock.now() + 0.1)
        assert firmware.mode == "reference" and firmware.applied.any()
        await driver.close()

    asyncio.run(main())
    assert firmware.stats.kinds["REFERENCE"] == 20
    assert not firmware.applied.any() and firmware.stats.stops == 1
    assert firmware.stats.kinds[MsgType.STOP.name] == 1


def test_the_recording_shows_what_the_limb_applied(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A limb whose own thermal budget is small (2 duty-seconds a coil) cuts a saturated
    step the host's budget (off here) lets through: the recording shows the duties the limb
    applied beside those commanded, flags the ticks and says so in an event."""
    import daq.emulator.thermal as thermal_module
    from daq.analysis.report import report_row

    monkeypatch.setattr(thermal_module, "THERMAL_CAPACITY", 2 * 1000 * 10_000)
    driver, firmware, _, clock = memory_limb()
    out = tmp_path / "cut.mcap"
    run_loop(
        driver,
        clock,
        out,
        duration=5.0,
        amplitude_deg=90.0,
        step_off_s=10.0,
        safety=SafetyLimits(thermal_max_mean_duty=1.0),
    )
    frame = daq.load(out)
    assert firmware.stats.thermal_cuts > 50
    limb_cut = (frame["limit_flags"] & 4).astype(bool)
    assert limb_cut.sum() > 100 and not (frame["limit_flags"] & 2).any()
    applied, commanded = frame["u1_applied"].abs(), frame["u1"].abs()
    assert (applied[limb_cut] < commanded[limb_cut] - 0.05).mean() > 0.9
    assert applied.mean() < commanded.mean() - 0.1
    assert frame.attrs["trial"]["loop"]["applied_duties"].startswith("reported by the limb")
    said = [message for kind, message in events(out) if kind == "duty-limited"]
    assert said and "the limb cut the command" in said[0]
    assert link_stat(out, "duty_limited_seen") == len(said)
    row = report_row(frame)
    assert row["u1_duty"] == pytest.approx(applied.mean())


def test_a_simulated_limb_applies_what_it_was_commanded(tmp_path: Path) -> None:
    out = tmp_path / "sim.mcap"
    assert run_trial(TrialSpec(duration_s=1.0), out).ok
    frame = daq.load(out)
    np.testing.assert_array_equal(frame["u1_applied"], frame["u1"])
    np.testing.assert_array_equal(frame["u2_applied"], frame["u2"])
    assert frame.attrs["trial"]["loop"]["applied_duties"].startswith("the commanded ones")
