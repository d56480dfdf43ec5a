"""The emulated firmware on a real pty, and `daq emulate` as a process with
`daq run --driver serial` against it (its protocol, safety duties and faults on a time of the
test's choosing are in ``tests/unit/test_emulator.py``)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import daq
from daq.emulator.firmware import LimbFirmware
from daq.emulator.pty import PtyEmulator
from daq.link.framing import Frame, FrameDecoder, encode_frame
from daq.link.messages import (
    Config,
    Hello,
    HelloReply,
    Param,
    Pwm,
    Telemetry,
)
from tests.support import PYTHON, CliResult, default_sigint

DAQ_RUN_SERIAL = (
    *(PYTHON, "-m", "daq", "run", "-t", "step", "--step-on", "0"),
    *("--driver", "serial", "--port"),
)


@pytest.fixture
def pty_limb() -> Iterator[PtyEmulator]:
    with PtyEmulator(LimbFirmware(seed=4)) as emulator:
        yield emulator


def test_the_pty_is_a_raw_serial_device(pty_limb: PtyEmulator) -> None:
    import serial

    port = serial.Serial(pty_limb.path, 115200, timeout=0.5)
    try:
        # Bytes a cooked tty would eat or rewrite (Ctrl-C, LF to CR LF), then a frame.
        port.write(b"\x03\x0a\x0d\x00" + encode_frame(Hello(1), 0))
        decoder = FrameDecoder("device")
        frames: list[Frame] = []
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
    # A warning may come first: a host descheduled on a loaded machine stalls, and says so.
    lines = [line for line in err.splitlines() if line.strip()]
    assert all(line.startswith("warning: ") for line in lines[:-1]), err
    assert "Traceback" not in err
    assert lines[-1].startswith("error: trial ended early (link-lost)") and str(lost) in lines[-1]
    frame = daq.load(lost)
    assert frame.attrs["complete"] is True
    assert frame.attrs["outcome"]["exit_status"] == "link-lost"
    assert "disconnected" in frame.attrs["outcome"]["reason"]
    assert 0 < len(frame) < 3000
    messages = [e["message"] for e in frame.attrs["events"]]
    assert any("could not send the final zero command" in m for m in messages)
    assert any("watchdog" in m for m in messages)


def test_pwm_ends_off_however_the_host_ends(tmp_path: Path) -> None:
    """SIGTERM, SIGKILL and Ctrl-C twice, each host against its own limb, all at once.

    Each host is signalled the moment its limb's coils are driven, so a heavily loaded
    machine has as little time as possible to starve a link past its 0.5 s timeout."""
    ways = ("sigterm", "sigkill", "double-ctrl-c")
    limbs = {how: PtyEmulator(LimbFirmware(seed=5)).start() for how in ways}
    trials: dict[str, subprocess.Popen[str]] = {}

    def double_ctrl_c(trial: subprocess.Popen[str]) -> None:
        trial.send_signal(signal.SIGINT)
        trial.send_signal(signal.SIGINT)

    signals: dict[str, Callable[[subprocess.Popen[str]], None]] = {
        "sigterm": lambda trial: trial.terminate(),
        "sigkill": lambda trial: trial.kill(),
        "double-ctrl-c": double_ctrl_c,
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

            def pwm_off(firmware: LimbFirmware = limb.firmware) -> bool:
                return not firmware.applied.any()

            assert wait_until(pwm_off), f"{how}: PWM stayed on"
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
