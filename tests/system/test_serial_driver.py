"""The serial driver against the emulated limb on real pseudo-terminals (and pyserial's
``loop://``): trials, link loss and every way a port can be wrong. The protocol's logic —
faults, timeouts, safety stops — is tested on the virtual clock in ``test_link_driver.py``;
what is here needs real I/O. The checks that need no port are in
``tests/unit/test_serial_driver.py``."""

from __future__ import annotations

import asyncio
import os
import tty
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import serial

import daq
from daq.core.clock import VirtualClock, WallClock
from daq.core.errors import (
    LinkLostError,
    ProtocolError,
)
from daq.core.loop import TimingLoop
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.drivers import make_driver
from daq.drivers.link import LinkSettings
from daq.drivers.serial import STALLED_LIMIT_S, SerialDriver, SerialTransport
from daq.emulator.faults import Faults
from daq.emulator.firmware import LimbFirmware
from daq.emulator.pty import PtyEmulator
from daq.recording.writer import McapRecorder
from daq.trial.spec import TrialSpec, run_trial, trial_info
from tests.support import CliResult, assert_one_clear_line, run_cli

EmulatorFactory = Callable[..., PtyEmulator]


@pytest.fixture
def emulated() -> Iterator[EmulatorFactory]:
    started: list[PtyEmulator] = []

    def start(faults: Faults | None = None, seed: int = 0) -> PtyEmulator:
        emulator = PtyEmulator(LimbFirmware(seed=seed, faults=faults)).start()
        started.append(emulator)
        return emulator

    yield start
    for emulator in started:
        emulator.stop()


def trial(port: str, tmp_path: Path, duration: float = 1.0, **spec: object) -> None:
    """A real trial through run_trial (MCAP and all) on the serial driver."""
    settings = TrialSpec(
        driver="serial",
        driver_options={"port": port},
        duration_s=duration,
        reference="step",
        step_on_s=0.0,
        **spec,  # type: ignore[arg-type]
    )
    run_trial(settings, tmp_path / "t.mcap")


def test_a_trial_over_a_pty(emulated: EmulatorFactory, tmp_path: Path) -> None:
    limb = emulated()
    trial(limb.path, tmp_path)
    frame = daq.load(tmp_path / "t.mcap")
    outcome = frame.attrs["outcome"]
    assert outcome["exit_status"] == "success"
    assert len(frame) + int(outcome["overruns"]) == 100
    assert frame["sensor_sequence"].is_monotonic_increasing
    # The limb saw the loop's commands, then the final zero and a STOP.
    firmware = limb.firmware
    assert firmware.stats.stops == 1
    assert not firmware.applied.any() and not firmware.session
    assert firmware.stats.kinds["PWM"] >= len(frame) + 1
    driver_info = frame.attrs["trial"]["driver"]
    assert driver_info["transport"]["port"] == limb.path
    assert "never reconnect" in driver_info["reconnect_policy"]
    events = {e["kind"]: e["message"] for e in frame.attrs["events"]}
    assert "protocol 1" in events["device"]
    assert (
        "bad_frames=0 " in events["link-stats"] and "limb_rx_bad_frames=0" in events["link-stats"]
    )


def test_a_mute_limb_on_a_pty_still_gets_its_final_zero_and_stop(
    emulated: EmulatorFactory, tmp_path: Path
) -> None:
    limb = emulated(Faults(mute_after_s=1.0))  # 1 s after the host's HELLO
    trial(limb.path, tmp_path, duration=30.0)
    frame = daq.load(tmp_path / "t.mcap")
    assert frame.attrs["outcome"]["exit_status"] == "link-lost"
    assert "no frame from the limb" in frame.attrs["outcome"]["reason"]
    messages = [e["message"] for e in frame.attrs["events"]]
    assert not any("could not send the final zero command" in m for m in messages)
    assert "commanded off" in messages
    # STOP travelled over the real port: the firmware closed the session by command.
    assert asyncio.run(_wait(lambda: limb.firmware.stats.stops == 1))
    assert not limb.firmware.applied.any() and not limb.firmware.session


def test_the_stall_check_runs_on_the_trials_clock() -> None:
    """Nobody reads the pty: the OS buffer fills, and only the trial's clock says for how long."""
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    clock = VirtualClock()
    transport = SerialTransport(os.ttyname(slave), clock=clock)

    async def fill(frame: bytes) -> None:
        dropped = transport.superseded
        for _ in range(100_000):  # until the kernel's buffer is full: a frame is dropped
            await transport.write(frame)
            if transport.superseded > dropped:
                return
        raise AssertionError("the pty never filled")

    async def main() -> None:
        await transport.open()
        frame = bytes(range(1, 21))
        # The kernel moves pty data between its buffers asynchronously, so a full buffer can
        # gain room once more; a write that finds room restarts the stall timer, so fill
        # again. Only the trial's clock moves: no wall time has to pass for the stall.
        for _ in range(20):
            await fill(frame)
            await transport.write(frame)  # still full, but no time has passed on the clock
            clock.advance(STALLED_LIMIT_S + 0.1)
            try:
                await transport.write(frame)
            except LinkLostError as exc:
                lost = str(exc)
                break
        else:
            raise AssertionError("a pty full for the stall limit of trial time never failed")
        assert "stopped reading commands" in lost
        await transport.close()

    try:
        asyncio.run(main())
    finally:
        os.close(master)
        os.close(slave)


def test_link_loss_mid_trial_keeps_the_recording_and_the_limb_switches_off(
    emulated: EmulatorFactory, tmp_path: Path
) -> None:
    limb = emulated()
    spec = TrialSpec(
        driver="serial",
        driver_options={"port": limb.path},
        duration_s=30.0,
        reference="step",
        step_on_s=0.0,
    )

    loops: list[TimingLoop] = []
    driver = make_driver("serial", WallClock(), {"port": limb.path})
    recorder = McapRecorder(tmp_path / "lost.mcap")

    async def main() -> None:
        controller, reference = spec.make_controller(), spec.make_reference()
        info = trial_info(spec, controller, reference, driver.describe(), "WallClock")
        loop = TimingLoop(
            driver,
            controller,
            reference,
            WallClock(),
            spec.loop_settings(),
            SafetyMonitor(spec.safety, spec.loop_settings().period_s),
            [recorder],
        )
        loops.append(loop)

        async def cut() -> None:
            while not limb.firmware.applied.any() or recorder.samples < 20:
                await asyncio.sleep(0.01)
            await asyncio.to_thread(limb.cut)

        cutter = asyncio.create_task(cut())
        await loop.run(info)
        await cutter

    asyncio.run(main())
    outcome = loops[0].outcome
    assert outcome is not None and outcome.exit_status == "link-lost"
    assert "lost" in outcome.reason
    frame = daq.load(tmp_path / "lost.mcap")
    assert frame.attrs["complete"] is True and frame.attrs["outcome"]["exit_status"] == "link-lost"
    assert len(frame) == outcome.ticks >= 20
    # The loop's last command was zero; it could not go out, so the limb's watchdog acted.
    assert isinstance(driver, SerialDriver)
    assert driver.last_command is not None and not driver.last_command.any()
    assert asyncio.run(_wait(lambda: not limb.firmware.applied.any()))
    assert limb.firmware.stats.watchdog_trips >= 1 and limb.firmware.stats.stops == 0
    messages = [e["message"] for e in frame.attrs["events"]]
    assert any("could not send the final zero command" in m for m in messages)
    assert any("link down at close" in m for m in messages)


async def _wait(done: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not done():
        if loop.time() > end:
            return False
        await asyncio.sleep(0.01)
    return True


def test_a_port_passed_in_is_used_and_left_open(emulated: EmulatorFactory) -> None:
    limb = emulated()
    port = serial.Serial(limb.path, 115200)

    async def main() -> None:
        driver = SerialDriver(port)
        await driver.connect()
        measurement = await driver.read()
        await driver.send(np.array([0.2, 0.0]))
        port.write(b"\x05\x01\x00")  # line noise towards the limb
        for _ in range(100):
            await asyncio.sleep(0.01)
            await driver.read()
            await driver.send(np.array([0.2, 0.0]))
        await driver.close()
        assert np.isfinite(measurement.yaw_deg)
        events = driver.drain_events()
        assert ("limb-rx-error", "the limb received a bad frame from the host") in events
        stats = next(message for kind, message in events if kind == "link-stats")
        assert "limb_rx_bad_frames=1 " in stats

    try:
        asyncio.run(main())
        assert port.is_open
        assert limb.firmware.stats.stops == 1
    finally:
        port.close()


def test_loop_url_echoes_our_own_frames_and_is_refused() -> None:
    # pyserial's loop:// hands every byte written back: the host hears its own HELLOs.
    driver = SerialDriver("loop://", settings=LinkSettings(hello_attempts=2, hello_timeout_s=0.1))
    with pytest.raises(ProtocolError, match="not in the daq link protocol") as caught:
        asyncio.run(driver.connect())
    assert "wrong-direction 2" in str(caught.value)


def test_a_built_loop_port_is_accepted_too() -> None:
    port = serial.serial_for_url("loop://", timeout=0)
    driver = SerialDriver(port, settings=LinkSettings(hello_attempts=1, hello_timeout_s=0.05))
    with pytest.raises(ProtocolError):
        asyncio.run(driver.connect())
    assert port.is_open  # the caller's port is the caller's to close
    port.close()


def test_cli_busy_port(
    cli: Callable[..., CliResult], tmp_path: Path, emulated: EmulatorFactory
) -> None:
    limb = emulated()
    holder = serial.Serial(limb.path, exclusive=True)
    try:
        assert_one_clear_line(run_cli(cli, tmp_path, "--port", limb.path), "is busy")
    finally:
        holder.close()


def test_cli_wrong_protocol_version(
    cli: Callable[..., CliResult], tmp_path: Path, emulated: EmulatorFactory
) -> None:
    limb = emulated(Faults(protocol_version=2))
    line = assert_one_clear_line(run_cli(cli, tmp_path, "--port", limb.path), "version 2")
    assert "this daq speaks version 1" in line
    assert not limb.firmware.session and not limb.firmware.applied.any()


def test_cli_legacy_firmware_is_a_protocol_error(
    cli: Callable[..., CliResult], tmp_path: Path, emulated: EmulatorFactory
) -> None:
    limb = emulated(Faults(legacy_ascii=True))
    assert_one_clear_line(
        run_cli(cli, tmp_path, "--port", limb.path), "not in the daq link protocol", "baud rate"
    )


def test_cli_nothing_behind_the_port(cli: Callable[..., CliResult], tmp_path: Path) -> None:
    master, slave = os.openpty()  # a real tty that nobody answers on
    tty.setraw(slave)
    try:
        line = assert_one_clear_line(
            run_cli(cli, tmp_path, "--port", os.ttyname(slave)), "no limb answered"
        )
        assert "3 HELLOs" in line
    finally:
        os.close(master)
        os.close(slave)


def test_a_second_interrupt_during_shutdown_stops_at_once_with_pwm_off(
    emulated: EmulatorFactory, tmp_path: Path
) -> None:
    """Ctrl-C twice: the first starts the safe stop, the second cuts it short."""
    limb = emulated()
    firmware = limb.firmware
    driver = SerialDriver(limb.path)
    spec = TrialSpec(driver="serial", driver_options={"port": limb.path}, duration_s=30.0)
    controller, reference = spec.make_controller(), spec.make_reference()
    recorder = McapRecorder(tmp_path / "twice.mcap")
    loop = TimingLoop(
        driver,
        controller,
        reference,
        WallClock(),
        spec.loop_settings(),
        SafetyMonitor(SafetyLimits(), spec.loop_settings().period_s),
        [recorder],
    )
    info = trial_info(spec, controller, reference, driver.describe(), "WallClock")

    async def main() -> None:
        task = asyncio.create_task(loop.run(info))
        assert await _wait(lambda: bool(firmware.applied.any()) and recorder.samples > 10)
        firmware.faults.mute_after_s = 0.0  # the limb stops answering: close() will wait
        beats = firmware.stats.kinds.get("HEARTBEAT", 0)
        task.cancel()  # first Ctrl-C
        # The final zero goes out, then close() waits for the limb's closing heartbeat.
        assert await _wait(lambda: firmware.stats.kinds.get("HEARTBEAT", 0) > beats)
        task.cancel()  # second Ctrl-C, while the shutdown waits
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
    assert not firmware.applied.any()  # the loop's final zero arrived before the second stop
    assert firmware.stats.stops == 0  # the STOP never went: the shutdown was cut short
    assert loop.outcome is not None and loop.outcome.exit_status == "abort"
    assert loop.outcome.reason == "interrupted (Ctrl-C); shutdown cut short by a second interrupt"
    frame = daq.load(tmp_path / "twice.mcap")
    assert frame.attrs["complete"] is True and frame.attrs["outcome"]["reason"] == (
        loop.outcome.reason
    )
