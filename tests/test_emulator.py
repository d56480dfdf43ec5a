"""The emulated firmware: its protocol, its safety duties, its faults — and `daq emulate` as
a process on a real pty, with `daq run --driver serial` against it."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

import daq
from daq.emulator.control import paper_controller
from daq.emulator.firmware import Faults, LimbFirmware
from daq.emulator.pty import PtyEmulator
from daq.link.framing import FrameDecoder, encode_frame
from daq.link.messages import (
    ANGLE_INVALID,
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
from tests.conftest import PYTHON, CliResult, default_sigint

STEP = 0.001
# A step from the first tick, so the coils are driven when the host is stopped.
DAQ_RUN_SERIAL = (
    *(PYTHON, "-m", "daq", "run", "-t", "step", "--step-on", "0"),
    *("--driver", "serial", "--port"),
)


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


@pytest.fixture
def pty_limb() -> Iterator[PtyEmulator]:
    with PtyEmulator(LimbFirmware(seed=4)) as emulator:
        yield emulator


@pytest.mark.system
def test_the_pty_is_a_raw_serial_device(pty_limb: PtyEmulator) -> None:
    import serial

    port = serial.Serial(pty_limb.path, 115200, timeout=0.5)
    try:
        # Bytes a cooked tty would eat or rewrite (Ctrl-C, LF to CR LF), then a frame.
        port.write(b"\x03\x0a\x0d\x00" + encode_frame(Hello(1), 0))
        decoder = FrameDecoder("device")
        frames = []
        deadline = time.monotonic() + 5
        while not frames and time.monotonic() < deadline:
            frames = decoder.feed(port.read(64))
        assert isinstance(frames[0].message, HelloReply)
        # The stray bytes arrived as they were: one frame, too short (3 bytes), nothing else.
        assert pty_limb.firmware.stats.rx_bad_frames == 1
        assert "bad frame (short)" in pty_limb.firmware.stats.last_rx_error
        assert "[3 bytes: 03 0a 0d]" in pty_limb.firmware.stats.last_rx_error
    finally:
        port.close()


def start_emulator(*args: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [PYTHON, "-m", "daq", "emulate", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    path = proc.stdout.readline().strip()
    assert path.startswith("/dev/"), proc.stderr.read() if proc.stderr else path
    return proc, path


def wait_for_samples(out: Path, proc: subprocess.Popen[str]) -> None:
    """Until the recording (flushed at least once a second) holds samples."""
    deadline = time.monotonic() + 60
    while True:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        if out.exists():
            try:
                if len(daq.load(out)) > 0:
                    return
            except daq.DaqError:
                pass  # not even one chunk yet
        time.sleep(0.2)


@pytest.mark.system
def test_daq_run_over_daq_emulate_then_the_emulator_dies(
    tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    """The done-when scenario, shortened: a real trial over OS serial I/O, then link loss."""
    emulator, port = start_emulator("--link", str(tmp_path / "limb"))
    try:
        ok = tmp_path / "ok.mcap"
        # In this process, by the symlink that `--link` keeps pointing at the pty.
        run = cli(*DAQ_RUN_SERIAL[3:], tmp_path / "limb", "-d", "1.5", "-q", "--out", ok)
        assert run.code == 0, run.err
        frame = daq.load(ok)
        outcome = frame.attrs["outcome"]
        assert outcome["exit_status"] == "success"
        assert len(frame) + int(outcome["overruns"]) == 150
        kinds = [e["kind"] for e in frame.attrs["events"]]
        assert {"device", "link-stats", "actuators"} <= set(kinds)
        assert "bad_frames=0 " in next(
            e["message"] for e in frame.attrs["events"] if e["kind"] == "link-stats"
        )

        lost = tmp_path / "lost.mcap"
        trial = subprocess.Popen(
            [*DAQ_RUN_SERIAL, port, "-d", "30", "--quiet", "--out", str(lost)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        wait_for_samples(lost, trial)
        emulator.kill()
        _, err = trial.communicate(timeout=30)
    finally:
        if emulator.poll() is None:
            emulator.kill()
        emulator.communicate(timeout=10)  # reaps it and closes its pipes
    assert trial.returncode == 1, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith("error: trial ended early (link-lost)") and str(lost) in lines[0]
    frame = daq.load(lost)
    assert frame.attrs["complete"] is True
    assert frame.attrs["outcome"]["exit_status"] == "link-lost"
    assert "disconnected" in frame.attrs["outcome"]["reason"]
    assert 0 < len(frame) < 3000
    messages = [e["message"] for e in frame.attrs["events"]]
    assert any("could not send the final zero command" in m for m in messages)
    assert any("watchdog" in m for m in messages)


@pytest.mark.system
def test_pwm_ends_off_however_the_host_ends(tmp_path: Path) -> None:
    """SIGTERM, SIGKILL and Ctrl-C twice, each host against its own limb, all at once.

    Each host is signalled the moment its limb's coils are driven, so a heavily loaded
    machine has as little time as possible to starve a link past its 0.5 s timeout."""
    ways = ("sigterm", "sigkill", "double-ctrl-c")
    limbs = {how: PtyEmulator(LimbFirmware(seed=5)).start() for how in ways}
    trials: dict[str, subprocess.Popen[str]] = {}
    signals = {
        "sigterm": lambda trial: trial.terminate(),
        "sigkill": lambda trial: trial.kill(),
        "double-ctrl-c": lambda trial: (
            trial.send_signal(signal.SIGINT),
            trial.send_signal(signal.SIGINT),
        ),
    }
    try:
        for how, limb in limbs.items():
            trials[how] = subprocess.Popen(
                [*DAQ_RUN_SERIAL, limb.path, "-d", "60", "-q", "-o", str(tmp_path / f"{how}.mcap")],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                preexec_fn=default_sigint,
            )
        pending = set(ways)
        deadline = time.monotonic() + 120
        while pending:
            assert time.monotonic() < deadline, f"coils never driven: {sorted(pending)}"
            for how in sorted(pending):
                assert trials[how].poll() is None, (how, trials[how].communicate())
                if limbs[how].firmware.applied.any():
                    signals[how](trials[how])
                    pending.discard(how)
            time.sleep(0.005)
        errors = {how: trial.communicate(timeout=60)[1] for how, trial in trials.items()}
        for how, limb in limbs.items():
            assert wait_until(lambda f=limb.firmware: not f.applied.any()), f"{how}: PWM stayed on"
    finally:
        for trial in trials.values():
            if trial.poll() is None:
                trial.kill()
                trial.communicate()
        for limb in limbs.values():
            limb.stop()

    # SIGTERM: a clean stop — the final zero, STOP acknowledged, the recording closed.
    assert trials["sigterm"].returncode == 143, errors["sigterm"]
    assert limbs["sigterm"].firmware.stats.stops == 1
    frame = daq.load(tmp_path / "sigterm.mcap")
    assert frame.attrs["complete"] is True
    assert "interrupted (SIGTERM)" in frame.attrs["outcome"]["reason"]
    assert "the limb acknowledged STOP: PWM off" in [e["message"] for e in frame.attrs["events"]]
    # SIGKILL: no cleanup at all — the firmware's watchdog switched the coils off.
    assert trials["sigkill"].returncode == -signal.SIGKILL
    killed = limbs["sigkill"].firmware.stats
    assert killed.watchdog_trips >= 1 and killed.stops == 0
    # Ctrl-C twice: stops at once, no traceback; the final zero, STOP or the watchdog did it.
    assert trials["double-ctrl-c"].returncode in (130, -signal.SIGINT), errors["double-ctrl-c"]
    assert "Traceback" not in errors["double-ctrl-c"]
    twice = limbs["double-ctrl-c"].firmware.stats
    assert twice.stops + twice.watchdog_trips >= 1
    # None of them needed the emulator's own switch-off at exit.
    assert not any(limb.switched_off_at_exit for limb in limbs.values())


def wait_until(done: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@pytest.mark.system
def test_emulate_reports_its_state_on_exit(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    precious = tmp_path / "precious.txt"
    precious.write_text("keep me")
    refused = cli("emulate", "--link", precious)
    assert refused.code == 1 and "not a symlink" in refused.err
    assert precious.read_text() == "keep me"
    proc, path = start_emulator()
    assert os.path.exists(path)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "emulator stopped: sessions 0" in err and "PWM at exit: off" in err


@pytest.mark.system
def test_emulate_switches_pwm_off_when_it_exits() -> None:
    """SIGTERM while a host drives the coils: the emulator, like firmware, ends with PWM off."""
    import serial

    proc, path = start_emulator()
    port = serial.Serial(path, 115200, timeout=0)
    try:
        decoder = FrameDecoder("device")
        port.write(encode_frame(Hello(1), 0))
        port.write(encode_frame(Config(Param.WATCHDOG_MS, 10_000), 1))  # no watchdog help
        driven = False
        deadline = time.monotonic() + 30
        seq = 2
        while not driven:
            assert time.monotonic() < deadline, "the emulator never applied the command"
            port.write(encode_frame(Pwm(5000, 0), seq))
            seq += 1
            time.sleep(0.02)
            driven = any(
                isinstance(f.message, Telemetry) and f.message.u1 == 5000
                for f in decoder.feed(port.read(4096))
            )
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        port.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "PWM at exit: off (the coils were driven: switched off at exit)" in err


@pytest.mark.system
def test_a_link_in_use_is_refused_and_a_stale_one_replaced(tmp_path: Path) -> None:
    link = tmp_path / "limb"
    first, first_path = start_emulator("--link", str(link))
    try:
        second = subprocess.run(
            [PYTHON, "-m", "daq", "emulate", "--link", str(link)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert second.returncode == 1, second.stderr
        lines = [line for line in second.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith(f"error: --link {link} is in use")
        assert first_path in lines[0] and second.stdout == ""
        assert os.readlink(link) == first_path  # the first one keeps its link
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=30)
    finally:
        if first.poll() is None:
            first.kill()
            first.communicate()
    assert not link.is_symlink()  # removed by its owner on exit

    # An emulator killed outright leaves its link behind: the next one takes it over.
    killed, _ = start_emulator("--link", str(link))
    killed.kill()
    killed.communicate(timeout=30)
    assert link.is_symlink()
    again, again_path = start_emulator("--link", str(link))
    try:
        assert os.readlink(link) == again_path
    finally:
        again.send_signal(signal.SIGTERM)
        again.communicate(timeout=30)
    assert not link.is_symlink()
