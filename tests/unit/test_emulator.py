"""The emulated firmware: its protocol, its safety duties, its faults, on a time of the test's
choosing (the pty and `daq emulate` as a process are in ``tests/system/test_emulator.py``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from daq.emulator.control import paper_controller
from daq.emulator.faults import Faults
from daq.emulator.firmware import LimbFirmware
from daq.link.framing import FrameDecoder, encode_frame
from daq.link.messages import (
    ANGLE_INVALID,
    PROTOCOL_VERSION,
    Ack,
    Config,
    Heartbeat,
    HeartbeatReply,
    Hello,
    HelloReply,
    Message,
    Param,
    Pwm,
    Reference,
    Result,
    Status,
    Stop,
    Telemetry,
)
from tests.support import CliResult

STEP = 0.001
# A step from the first tick, so the coils are driven when the host is stopped.


class Host:
    """Talks to a firmware directly, on a time of the test's choosing: no I/O, no clock."""

    def __init__(self, firmware: LimbFirmware) -> None:
        self.firmware = firmware
        self.decoder = FrameDecoder("device")
        self.t = 0.0
        self.seq = 0
        self.received: list[tuple[int, Message]] = []

    def send(self, message: Message, seq: int | None = None) -> int:
        used = self.seq if seq is None else seq
        self.seq = used + 1
        self.firmware.receive(encode_frame(message, used), self.t)
        return used

    def run(self, seconds: float) -> list[Message]:
        """Let time pass in 1 ms steps; the messages the firmware sent meanwhile."""
        got: list[Message] = []
        end = self.t + seconds
        while self.t < end - 1e-12:
            self.t = round(self.t + STEP, 9)
            for chunk in self.firmware.advance(self.t):
                for frame in self.decoder.feed(chunk):
                    self.received.append((frame.seq, frame.message))
                    got.append(frame.message)
        return got

    def hello(self) -> HelloReply:
        self.send(Hello(1))
        replies = [m for m in self.run(0.002) if isinstance(m, HelloReply)]
        assert len(replies) == 1
        return replies[0]


def telemetry(messages: list[Message]) -> list[Telemetry]:
    return [m for m in messages if isinstance(m, Telemetry)]


def acks(messages: list[Message]) -> list[Ack]:
    return [m for m in messages if isinstance(m, Ack)]


@pytest.fixture
def host() -> Host:
    return Host(LimbFirmware(seed=1))


def test_hello_opens_a_session_and_telemetry_streams(host: Host) -> None:
    assert telemetry(host.run(0.2)) == []  # nothing before HELLO
    reply = host.hello()
    assert reply.protocol_version == 1 and reply.capabilities == 0x01  # no firmware control
    assert reply.watchdog_ms == 500
    assert host.received[0][0] == 0  # the reply restarts the limb's sequence at 0
    frames = telemetry(host.run(1.0))
    expected = reply.telemetry_hz * 1.0
    assert abs(len(frames) - expected) <= 2
    assert all(f.flags == 0 for f in frames)
    seqs = [s for s, m in host.received if isinstance(m, Telemetry)]
    assert seqs == list(range(1, len(seqs) + 1))
    times = [f.device_time_us for f in frames]
    assert times == sorted(times)


def test_a_different_version_is_answered_but_refused() -> None:
    old = Host(LimbFirmware(faults=Faults(protocol_version=2)))
    old.send(Hello(1))
    (reply,) = old.run(0.01)
    assert isinstance(reply, HelloReply) and reply.protocol_version == 2
    assert not old.firmware.session
    old.send(Pwm(5000, 5000))
    (ack,) = acks(old.run(0.05))
    assert ack.result == Result.NOT_IN_SESSION
    assert not old.firmware.applied.any()
    assert telemetry(old.run(0.2)) == []


def test_commands_before_hello_are_refused(host: Host) -> None:
    seq = host.send(Pwm(10000, 0))
    (ack,) = acks(host.run(0.01))
    assert (ack.acked_seq, ack.acked_type, ack.result) == (seq, 0x02, Result.NOT_IN_SESSION)
    assert not host.firmware.applied.any()


def test_pwm_is_applied_and_reported(host: Host) -> None:
    host.hello()
    host.send(Pwm(5000, -2500))
    frames = telemetry(host.run(0.1))
    np.testing.assert_allclose(host.firmware.applied, [0.5, -0.25])
    assert (frames[-1].u1, frames[-1].u2) == (5000, -2500)
    assert frames[-1].flags & Status.PWM_MODE


def test_watchdog_switches_pwm_off_and_says_so(host: Host) -> None:
    host.hello()
    host.send(Config(Param.WATCHDOG_MS, 100))
    for _ in range(5):  # commands every 50 ms keep it alive
        host.send(Pwm(8000, 8000))
        host.run(0.05)
    assert host.firmware.applied.any() and host.firmware.stats.watchdog_trips == 0
    frames = telemetry(host.run(0.2))  # then silence
    assert not host.firmware.applied.any()
    assert host.firmware.stats.watchdog_trips == 1
    assert frames[-1].flags & Status.WATCHDOG and (frames[-1].u1, frames[-1].u2) == (0, 0)
    host.send(Pwm(1000, 0))  # the next command clears the flag
    assert not telemetry(host.run(0.05))[-1].flags & Status.WATCHDOG


def test_heartbeats_do_not_feed_the_watchdog(host: Host) -> None:
    host.hello()
    host.send(Config(Param.WATCHDOG_MS, 100))
    host.send(Pwm(8000, 0))
    replies: list[HeartbeatReply] = []
    for _ in range(6):
        host.send(Heartbeat())
        replies += [m for m in host.run(0.05) if isinstance(m, HeartbeatReply)]
    assert not host.firmware.applied.any()
    assert host.firmware.stats.watchdog_trips == 1
    assert replies[-1].watchdog_trips == 1
    assert host.firmware.session  # but they keep the session


def test_stop_acks_switches_off_and_ends_the_session(host: Host) -> None:
    host.hello()
    host.send(Pwm(5000, 5000))
    host.run(0.02)
    seq = host.send(Stop())
    got = host.run(0.02)
    assert [(a.acked_seq, a.result) for a in acks(got)] == [(seq, Result.OK)]
    assert not host.firmware.applied.any() and not host.firmware.session
    assert telemetry(host.run(0.2)) == []


def test_session_times_out_when_the_host_goes_quiet(host: Host) -> None:
    host.hello()
    host.send(Config(Param.SESSION_TIMEOUT_MS, 300))
    host.send(Config(Param.WATCHDOG_MS, 10_000))
    host.send(Pwm(5000, 0))
    host.run(0.5)
    assert not host.firmware.session and not host.firmware.applied.any()
    assert host.firmware.stats.session_timeouts == 1


def test_config_is_checked(host: Host) -> None:
    host.hello()
    results = []
    for param, value in [(Param.WATCHDOG_MS, 5), (0x7F, 1), (Param.MAX_DUTY, 5000)]:
        host.send(Config(param, value))
        results += [a.result for a in acks(host.run(0.005))]
    assert results == [Result.BAD_VALUE, Result.UNKNOWN_PARAM, Result.OK]
    assert host.firmware.watchdog_ms == 500
    host.send(Pwm(9000, -100))
    last = telemetry(host.run(0.05))[-1]
    assert (last.u1, last.u2) == (5000, -100) and last.flags & Status.DUTY_LIMITED


def test_old_or_repeated_commands_never_override_newer_ones(host: Host) -> None:
    host.hello()
    host.send(Pwm(5000, 0), seq=10)
    host.send(Pwm(9000, 0), seq=9)  # older
    host.send(Pwm(9000, 0), seq=10)  # repeat
    host.run(0.01)
    np.testing.assert_allclose(host.firmware.applied, [0.5, 0.0])


def test_bad_frames_from_the_host_are_counted_and_flagged(host: Host) -> None:
    host.hello()
    host.firmware.receive(b"\x05\x01\x02\x00" + b"\x13" * 90 + b"\x00", host.t)
    frames = telemetry(host.run(0.05))
    assert frames[0].flags & Status.RX_ERROR and not frames[-1].flags & Status.RX_ERROR
    host.send(Heartbeat())
    (reply,) = [m for m in host.run(0.01) if isinstance(m, HeartbeatReply)]
    assert reply.rx_bad_frames == 2 == host.firmware.stats.rx_bad_frames


def test_reference_mode_runs_the_firmware_controller() -> None:
    host = Host(LimbFirmware(seed=1, controller=paper_controller))
    assert host.hello().capabilities == 0x03
    host.send(Reference.from_degrees(20.0, -15.0))
    frames = telemetry(host.run(0.3))
    assert frames[-1].flags & Status.REFERENCE_MODE
    assert host.firmware.applied.any()  # the limb computes and applies its own commands
    seq = host.send(Reference(ANGLE_INVALID, 0))
    assert [(a.acked_seq, a.result) for a in acks(host.run(0.01))] == [(seq, Result.BAD_VALUE)]
    host.run(0.6)  # no more references: the watchdog covers firmware control too
    assert not host.firmware.applied.any() and host.firmware.stats.watchdog_trips == 1


def test_without_a_control_law_reference_is_refused(host: Host) -> None:
    host.hello()
    seq = host.send(Reference(0, 0))
    assert [(a.acked_seq, a.result) for a in acks(host.run(0.01))] == [(seq, Result.UNKNOWN_TYPE)]
    assert host.firmware.mode == "idle"


def test_ble_disconnect_switches_off_at_once(host: Host) -> None:
    host.hello()
    host.send(Pwm(5000, 5000))
    host.run(0.01)
    host.firmware.disconnected(host.t)
    assert not host.firmware.applied.any() and not host.firmware.session


@pytest.mark.parametrize(
    ("faults", "check"),
    [
        (Faults(sensor_fault_after_s=0.1), "fault"),
        (Faults(sensor_stop_after_s=0.1), "stale"),
        (Faults(freeze_after_s=0.1), "frozen"),
        (Faults(mute_after_s=0.1), "mute"),
    ],
    ids=lambda v: v if isinstance(v, str) else "",
)
def test_sensor_and_link_faults(faults: Faults, check: str) -> None:
    host = Host(LimbFirmware(seed=2, faults=faults))
    host.hello()
    host.run(0.1)
    later = telemetry(host.run(0.5))
    if check == "fault":
        assert later and all(f.flags & Status.SENSOR_FAULT for f in later)
        assert all(f.yaw == f.pitch == ANGLE_INVALID for f in later)
    elif check == "stale":
        assert later and all(f.flags & Status.STALE for f in later[1:])
        assert len({(f.yaw, f.pitch, f.device_time_us) for f in later}) == 1
    elif check == "frozen":
        assert len(later) > 10 and not any(f.flags & Status.STALE for f in later)
        assert len({(f.yaw, f.pitch) for f in later}) == 1  # new samples, same values
        assert len({f.device_time_us for f in later}) == len(later)
    else:
        assert later == []


def test_corruption_and_drops_are_counted() -> None:
    host = Host(LimbFirmware(faults=Faults(corrupt_rate=0.3, drop_rate=0.1, seed=3)))
    host.send(Hello(1))
    host.run(2.0)
    stats = host.firmware.stats
    assert stats.corrupted > 0 and stats.dropped > 0
    # Each damaged frame is exactly one bad frame at the host; every other one arrives.
    assert host.decoder.stats.bad_frames == stats.corrupted
    assert host.decoder.stats.frames == stats.tx_frames - stats.corrupted


def test_latency_delays_every_frame() -> None:
    host = Host(LimbFirmware(faults=Faults(latency_s=0.05)))
    host.send(Hello(1))
    assert host.run(0.049) == []
    assert any(isinstance(m, HelloReply) for m in host.run(0.002))


def test_fault_times_count_from_the_hosts_connection() -> None:
    host = Host(LimbFirmware(faults=Faults(mute_after_s=0.5, sensor_fault_after_s=0.2)))
    host.run(3.0)  # the emulator has been up a while before the host connects
    host.hello()
    early = telemetry(host.run(0.15))
    assert len(early) > 10 and not any(f.flags & Status.SENSOR_FAULT for f in early)
    later = telemetry(host.run(0.3))  # 0.45 s into the session: the sensor failed at 0.2 s
    assert later and later[-1].flags & Status.SENSOR_FAULT
    assert telemetry(host.run(0.06))  # until 0.5 s after the connection
    assert telemetry(host.run(0.5)) == []  # then mute
    host.hello()  # the next trial's connection: the faults start over
    again = telemetry(host.run(0.15))
    assert len(again) > 10 and not any(f.flags & Status.SENSOR_FAULT for f in again)


def test_power_off_ends_pwm_and_the_session(host: Host) -> None:
    host.hello()
    host.send(Pwm(5000, -5000))
    host.run(0.01)
    assert host.firmware.applied.any()
    assert host.firmware.power_off(host.t) is True
    assert not host.firmware.applied.any() and not host.firmware.session
    assert host.firmware.power_off(host.t) is False  # already off


@pytest.mark.parametrize(
    "changes",
    [
        {"latency_s": float("nan")},
        {"latency_s": float("inf")},
        {"latency_s": -0.1},
        {"corrupt_rate": float("nan")},
        {"drop_rate": 1.5},
        {"garbage_every_s": 0.0},
        {"garbage_every_s": float("nan")},
        {"freeze_after_s": -1.0},
        {"mute_after_s": float("nan")},
        {"sensor_stop_after_s": float("inf")},
        {"protocol_version": 256},
    ],
    ids=str,
)
def test_faults_refuse_values_that_mean_nothing(changes: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(changes))):
        Faults(**changes)  # type: ignore[arg-type]


@pytest.mark.timeout(60)  # an option that slipped through would start serving, and hang
@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--latency-ms", "nan"),
        ("--latency-ms", "inf"),
        ("--latency-ms", "-1"),
        ("--latency-ms", "1e9"),
        ("--corrupt-rate", "nan"),
        ("--drop-rate", "-0.1"),
        ("--drop-rate", "inf"),
        ("--garbage-every", "0"),
        ("--garbage-every", "nan"),
        ("--garbage-every", "-inf"),
        ("--freeze-after", "-1"),
        ("--sensor-fault-after", "nan"),
        ("--sensor-stop-after", "inf"),
        ("--mute-after", "nan"),
        ("--mute-after", "-2"),
        ("--protocol-version", "256"),
        ("--protocol-version", "-1"),
        ("--seed", "-1"),
    ],
)
def test_emulate_refuses_every_bad_option(
    cli: Callable[..., CliResult], tmp_path: Path, option: str, value: str
) -> None:
    result = cli("emulate", "--link", tmp_path / "limb", option, value)
    assert result.code == 1, (result.code, result.err)
    lines = [line for line in result.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {option} "), result.err
    assert "Traceback" not in result.err and result.out == ""
    assert not (tmp_path / "limb").exists() and not (tmp_path / "limb").is_symlink()


# -- the pty, and `daq emulate` as a process ------------------------------------------------


def test_the_watchdog_acts_at_its_own_time_however_seldom_the_emulator_runs() -> None:
    """Run once after a long gap (a host process that stalled with the emulator in it), the
    emulator switches the coils off when a board polling every millisecond would have."""

    def pushed(polls: list[float]) -> LimbFirmware:
        firmware = LimbFirmware(seed=1)
        firmware.receive(encode_frame(Hello(PROTOCOL_VERSION), 0), 0.1)
        firmware.receive(encode_frame(Pwm(10_000, -10_000), 1), 0.1)
        for t in polls:
            firmware.advance(t)
        return firmware

    seldom = pushed([1.5])
    often = pushed([0.1 + k / 1000 for k in range(1, 1401)])
    assert seldom.stats.watchdog_trips == often.stats.watchdog_trips == 1
    assert not seldom.applied.any()
    np.testing.assert_allclose(seldom.true_angles_deg, often.true_angles_deg, atol=1e-3)
