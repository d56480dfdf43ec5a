"""The limb's firmware in C (``firmware/``), built with CMake and checked against the spec and
against the Python emulator: two implementations of one protocol that must agree.

* On virtual time, through ctypes: the C core (``libdaqfw.so``) with daq's simulated limb
  behind a ctypes board, driven frame by frame exactly as the emulator's tests drive
  :class:`~daq.emulator.firmware.LimbFirmware`; both get the same script and the same limb,
  and their byte streams are compared whole.
* The protocol test vectors of ``docs/protocol.md`` through the C encoder and decoder.
* Firmware-side control: a whole REFERENCE-mode trial with the exported controller in the C
  core, and the host's controller over the same trial, command for command.
* In real time: ``daq run --driver serial`` against the compiled ``daq-limb`` on a pty.

Everything here builds C code or runs processes: ``system`` tests, skipped without a C
compiler and cmake. ``DAQ_FIRMWARE_BUILD`` points at a build to reuse (``nox -s firmware``).
"""

from __future__ import annotations

import ctypes
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import daq
from controllers import ControllerSettings, PlantModel, make_controller
from daq.core.samples import Measurement
from daq.emulator.control import paper_controller
from daq.link.framing import encode_frame
from daq.link.messages import angle_to_wire
from daq.sim.limb import SimulatedLimb
from daq.sim.params import LimbParams

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
PROTOCOL_MD = ROOT / "docs" / "protocol.md"
PYTHON = sys.executable


# -- the link protocol's host side, in one place (adapt here if daq.link moves) -------------


class Link:
    """daq's own implementation of the protocol: the frame codec, the messages, the emulator."""

    from daq.emulator.faults import Faults
    from daq.emulator.firmware import LimbFirmware
    from daq.link.framing import FrameDecoder
    from daq.link.messages import (
        MESSAGES,
        PROTOCOL_VERSION,
        Ack,
        Config,
        Heartbeat,
        HeartbeatReply,
        Hello,
        HelloReply,
        Message,
        MsgType,
        Param,
        Pwm,
        Reference,
        Result,
        Status,
        Stop,
        Telemetry,
    )

    # A function imported into a class body would be a method: these stay plain functions.
    paper_controller = staticmethod(paper_controller)
    encode_frame = staticmethod(encode_frame)
    angle_to_wire = staticmethod(angle_to_wire)


L = Link


# -- building the firmware -----------------------------------------------------------------


def _tools_or_skip() -> None:
    missing = [tool for tool in ("cmake", "cc") if shutil.which(tool) is None]
    if missing:
        pytest.skip(f"building the firmware needs {' and '.join(missing)}, not found on PATH")


def build_firmware(folder: Path, *options: str, targets: tuple[str, ...] = ()) -> Path:
    """Configure and build ``firmware/`` in ``folder`` with CMake ``-D`` options."""
    _tools_or_skip()
    generator = ["-G", "Ninja"] if shutil.which("ninja") else []
    configure = ["cmake", "-S", str(FIRMWARE), "-B", str(folder), *generator, *options]
    for command in (configure, ["cmake", "--build", str(folder), *_targets(targets)]):
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        assert result.returncode == 0, result.stdout + result.stderr
    return folder


def _targets(targets: tuple[str, ...]) -> list[str]:
    return ["--target", *targets] if targets else []


@pytest.fixture(scope="session")
def firmware_build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default build (the committed svd-hanus header, double precision)."""
    given = os.environ.get("DAQ_FIRMWARE_BUILD")
    if given:
        folder = Path(given)
        assert (folder / "libdaqfw.so").exists() and (folder / "daq-limb").exists(), given
        return folder
    return build_firmware(
        tmp_path_factory.mktemp("firmware"),
        "-DFW_SANITIZE=OFF",
        targets=("daqfw_shared", "daq-limb"),
    )


# -- the C core through ctypes, with the simulated limb as its board -----------------------


class Sample(ctypes.Structure):
    _fields_ = [("time_us", ctypes.c_uint32), ("yaw", ctypes.c_int16), ("pitch", ctypes.c_int16)]


SET_PWM = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int16, ctypes.c_int16)
READ_SENSOR = ctypes.CFUNCTYPE(ctypes.c_bool, ctypes.c_void_p, ctypes.POINTER(Sample))
WRITE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint8), ctypes.c_size_t)
MILLIS = ctypes.CFUNCTYPE(ctypes.c_uint32, ctypes.c_void_p)


class Board(ctypes.Structure):
    _fields_ = [
        ("context", ctypes.c_void_p),
        ("set_pwm", SET_PWM),
        ("read_sensor", READ_SENSOR),
        ("write", WRITE),
        ("millis", MILLIS),
        ("sensor_hz", ctypes.c_uint16),
    ]


class ControlStep(ctypes.Structure):
    _fields_ = [
        ("reference", ctypes.c_double * 2),
        ("measurement", ctypes.c_double * 2),
        ("unsaturated", ctypes.c_double * 2),
        ("proposed", ctypes.c_double * 2),
        ("applied", ctypes.c_int16 * 2),
    ]


STAT_FIELDS = [
    *("rx_bytes", "rx_frames", "rx_bad_frames"),
    *("bad_cobs", "bad_short", "bad_crc", "bad_overlong", "bad_unknown_type"),
    *("bad_wrong_direction", "bad_length", "tx_frames", "commands", "watchdog_trips"),
    *("sessions", "stops", "session_timeouts", "duty_limited", "thermal_cuts", "sensor_faults"),
]


class Stats(ctypes.Structure):
    _fields_ = [(name, ctypes.c_uint32) for name in STAT_FIELDS]


def load_core(folder: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(folder / "libdaqfw.so"))
    lib.fw_core_size.restype = ctypes.c_size_t
    lib.fw_init.argtypes = [ctypes.c_void_p, ctypes.POINTER(Board)]
    lib.fw_rx.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t]
    lib.fw_poll.argtypes = lib.fw_disconnected.argtypes = [ctypes.c_void_p]
    lib.fw_get_stats.argtypes = [ctypes.c_void_p]
    lib.fw_get_stats.restype = ctypes.POINTER(Stats)
    lib.fw_in_session.argtypes = lib.fw_get_mode.argtypes = [ctypes.c_void_p]
    lib.fw_in_session.restype = ctypes.c_bool
    lib.fw_get_applied.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_int16)]
    lib.fw_last_control_step.argtypes = [ctypes.c_void_p, ctypes.POINTER(ControlStep)]
    lib.fw_last_control_step.restype = ctypes.c_uint32
    lib.fw_frame_encode.argtypes = [
        ctypes.c_uint8,
        ctypes.c_uint16,
        ctypes.c_char_p,
        ctypes.c_size_t,
        ctypes.c_char_p,
    ]
    lib.fw_frame_encode.restype = ctypes.c_size_t
    return lib


@pytest.fixture(scope="session")
def core(firmware_build: Path) -> ctypes.CDLL:
    return load_core(firmware_build)


@dataclass
class SensorFaults:
    """What the sensor does wrong, as the emulator's faults of the same names: seconds after
    the host's connection (its last HELLO), starting over at each one."""

    freeze_after_s: float | None = None
    sensor_fault_after_s: float | None = None
    sensor_stop_after_s: float | None = None


class CFirmware:
    """The C core with the simulated limb behind it: the interface of ``LimbFirmware``
    (``receive``, ``advance``, ``disconnected``), on a time of the caller's choosing."""

    def __init__(
        self,
        lib: ctypes.CDLL,
        params: LimbParams | None = None,
        *,
        seed: int = 0,
        faults: SensorFaults | None = None,
    ) -> None:
        self.lib = lib
        self.params = params or LimbParams()
        self.limb = SimulatedLimb(self.params, seed=seed)
        self.limb.reset(0.0)
        self.faults = faults or SensorFaults()
        self._last_seq = self.limb.latest().sequence
        self._last_sample: Measurement = self.limb.latest()
        self._frozen: tuple[float, float] | None = None
        self._connected_at: float | None = None
        """When the host last said HELLO: the fault times count from here, as the emulator's."""
        self._line = L.FrameDecoder("host")  # the board's ear on the host's bytes, for HELLO
        self._now = 0.0
        self._ms = 0
        self._out: list[bytes] = []
        self._booting = True
        self.pwm_calls: list[tuple[float, int, int]] = []
        self._callbacks = (
            SET_PWM(self._set_pwm),
            READ_SENSOR(self._read_sensor),
            WRITE(self._write),
            MILLIS(lambda _: self._ms & 0xFFFFFFFF),
        )
        self.board = Board(None, *self._callbacks, round(self.params.sensor.rate_hz))
        self.core = ctypes.create_string_buffer(lib.fw_core_size())
        lib.fw_init(self.core, ctypes.byref(self.board))
        self._booting = False

    # -- the board --------------------------------------------------------------------------
    def _set_pwm(self, _: Any, u1: int, u2: int) -> None:
        if self._booting:
            return  # fw_init's own "coils off": the limb is at rest already
        self.pwm_calls.append((self._now, u1, u2))
        self.limb.send(self._now, np.array([u1, u2]) / 10_000.0)

    def _read_sensor(self, _: Any, out: Any) -> bool:
        f = self.faults
        sample = self.limb.latest()
        fresh = sample.sequence != self._last_seq
        if fresh:
            self._last_seq = sample.sequence
        if self._after(f.sensor_stop_after_s):
            sample, fresh = self._last_sample, False
        else:
            if self._after(f.freeze_after_s):
                if self._frozen is None:
                    self._frozen = (self._last_sample.yaw_deg, self._last_sample.pitch_deg)
                sample = Measurement(sample.time_s, *self._frozen, sample.sequence)
            if self._after(f.sensor_fault_after_s):
                sample = Measurement(sample.time_s, math.nan, math.nan, sample.sequence)
            if fresh:
                self._last_sample = sample
        out[0].time_us = round(sample.time_s * 1e6) & 0xFFFFFFFF
        out[0].yaw = L.angle_to_wire(sample.yaw_deg)
        out[0].pitch = L.angle_to_wire(sample.pitch_deg)
        return fresh

    def _write(self, _: Any, data: Any, length: int) -> None:
        self._out.append(ctypes.string_at(data, length))

    # -- the sensor's faults, timed from the host's connection as in the emulator -----------
    def _after(self, delay_s: float | None) -> bool:
        """Whether a fault set to start ``delay_s`` after the host's connection is on."""
        if delay_s is None or self._connected_at is None:
            return False
        return self._now >= self._connected_at + delay_s

    def _hear(self, data: bytes) -> None:
        """Every HELLO on the line, well formed as the core's decoder sees it, starts the
        fault times over (before the core handles it: its HELLO reads the sensor)."""
        frames = self._line.feed(data)
        self._line.take_errors()
        for frame in frames:
            if isinstance(frame.message, L.Hello):
                self._connected_at = self._now
                self._frozen = None
                if frame.message.protocol_version == L.PROTOCOL_VERSION:
                    self._last_sample = self.limb.latest()

    # -- what a transport calls ---------------------------------------------------------------
    def _at(self, now: float) -> None:
        if now < self._now:
            return
        self._now = now
        self._ms = math.floor(now * 1000 + 1e-6)  # the board's millisecond clock
        self.limb.advance(now)

    def receive(self, data: bytes, now: float) -> None:
        self._at(now)
        self._hear(data)
        self.lib.fw_rx(self.core, data, len(data))

    def advance(self, now: float) -> list[bytes]:
        self._at(now)
        self.lib.fw_poll(self.core)
        out, self._out = self._out, []
        return out

    def disconnected(self, now: float) -> None:
        self._at(now)
        self.lib.fw_disconnected(self.core)

    # -- state ----------------------------------------------------------------------------------
    @property
    def applied(self) -> np.ndarray[Any, Any]:
        duties = (ctypes.c_int16 * 2)()
        self.lib.fw_get_applied(self.core, duties)
        applied: np.ndarray[Any, Any] = np.array(list(duties)) / 10_000.0
        return applied

    @property
    def session(self) -> bool:
        return bool(self.lib.fw_in_session(self.core))

    @property
    def stats(self) -> Stats:
        stats: Stats = self.lib.fw_get_stats(self.core).contents
        return stats

    def control_step(self) -> tuple[int, ControlStep]:
        step = ControlStep()
        count = self.lib.fw_last_control_step(self.core, ctypes.byref(step))
        return count, step


STEP_S = 0.001


@dataclass
class Host:
    """Talks to a firmware (either implementation) with no I/O, on the test's time."""

    firmware: Any
    between_ticks: bool = False
    """Deliver frames half a millisecond after a tick: elapsed times then never equal a
    timeout exactly, where the emulator's float seconds and the core's integer milliseconds
    could round a tie differently (a 1 ms difference in when the watchdog trips)."""
    t: float = 0.0
    seq: int = 0
    wire: bytearray = field(default_factory=bytearray)
    received: list[Any] = field(default_factory=list)
    frames: list[tuple[int, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.decoder = L.FrameDecoder("device")

    def send(self, message: Any, seq: int | None = None) -> int:
        used = self.seq if seq is None else seq
        self.seq = used + 1
        self.firmware.receive(L.encode_frame(message, used), self._when())
        return used

    def raw(self, data: bytes) -> None:
        self.firmware.receive(data, self._when())

    def _when(self) -> float:
        return self.t + 0.0005 if self.between_ticks else self.t

    def run(self, seconds: float) -> list[Any]:
        got = []
        end = self.t + seconds
        while self.t < end - 1e-12:
            self.t = round(self.t + STEP_S, 9)
            for chunk in self.firmware.advance(self.t):
                self.wire += chunk
                for frame in self.decoder.feed(chunk):
                    self.frames.append((frame.seq, frame.message))
                    self.received.append(frame.message)
                    got.append(frame.message)
        return got


def telemetry(messages: list[Any]) -> list[Any]:
    return [m for m in messages if isinstance(m, L.Telemetry)]


# -- the protocol's test vectors through the C codec -------------------------------------------


def document_vectors() -> list[dict[str, str]]:
    vectors = []
    for block in re.findall(r"```vector\n(.*?)```", PROTOCOL_MD.read_text(encoding="utf-8"), re.S):
        vectors.append(
            {k: v.strip() for k, _, v in (line.partition(" ") for line in block.splitlines())}
        )
    return vectors


VECTORS = document_vectors()


def parse_message(text: str) -> tuple[int, Any]:
    kind, *assignments = text.split()
    values = {k: int(v, 0) for k, v in (a.split("=", 1) for a in assignments)}
    seq = values.pop("seq")
    return seq, L.MESSAGES[L.MsgType[kind]](**values)


def test_the_vectors_cover_every_message_type() -> None:
    assert {parse_message(v["message"])[1].TYPE for v in VECTORS} == set(L.MsgType)


@pytest.mark.parametrize("vector", VECTORS, ids=[v["name"] for v in VECTORS])
def test_document_vector_through_the_c_codec(core: ctypes.CDLL, vector: dict[str, str]) -> None:
    seq, message = parse_message(vector["message"])
    wire = bytes.fromhex(vector["wire"])
    payload = message.payload()
    out = ctypes.create_string_buffer(80)
    n = core.fw_frame_encode(message.TYPE, seq, payload, len(payload), out)
    assert out.raw[:n] == wire
    # and the C decoder, fed the wire byte by byte, gives back exactly the message
    decoded = decode_with_c(core, wire, from_host=message.TYPE < 0x80)
    assert decoded == [(int(message.TYPE), seq, payload)]
    wrong_way = decode_with_c(core, wire, from_host=message.TYPE >= 0x80)
    assert wrong_way == [("bad", 5)]  # FW_BAD_WRONG_DIRECTION


class Frame(ctypes.Structure):
    _fields_ = [
        ("type", ctypes.c_uint8),
        ("seq", ctypes.c_uint16),
        ("length", ctypes.c_uint8),
        ("payload", ctypes.c_uint8 * 59),
    ]


class Decoder(ctypes.Structure):
    _fields_ = [
        ("buffer", ctypes.c_uint8 * 65),
        ("length", ctypes.c_size_t),
        ("overlong", ctypes.c_bool),
        ("from_host", ctypes.c_bool),
    ]


def decode_with_c(core: ctypes.CDLL, wire: bytes, *, from_host: bool) -> list[Any]:
    decoder, frame, bad = Decoder(), Frame(), ctypes.c_int()
    core.fw_decoder_init(ctypes.byref(decoder), from_host)
    got: list[Any] = []
    for byte in wire:
        result = core.fw_decoder_feed(
            ctypes.byref(decoder), byte, ctypes.byref(frame), ctypes.byref(bad)
        )
        if result == 1:
            got.append((frame.type, frame.seq, bytes(frame.payload[: frame.length])))
        elif result == 3:
            got.append(("bad", bad.value))
    return got


def test_the_c_session_answers_as_the_document_shows(core: ctypes.CDLL) -> None:
    vectors = {v["name"]: bytes.fromhex(v["wire"]) for v in VECTORS}
    fw = CFirmware(core, seed=1)
    host = Host(fw)
    host.send(L.Pwm(10000, 0), seq=9)  # before HELLO
    host.run(0.001)
    assert bytes(host.wire) == vectors["ack-not-in-session"]
    host.wire.clear()
    host.raw(vectors["hello"])
    host.raw(vectors["config-watchdog"])
    host.run(0.001)
    assert bytes(host.wire[:15]) == vectors["hello-reply"]
    assert bytes(host.wire[15:26]) == vectors["ack-config"]


# -- the C core and the Python emulator, script for script ---------------------------------


def both(core: ctypes.CDLL, seed: int = 1, **faults: float) -> tuple[Host, Host]:
    sensor = SensorFaults(**faults)
    emulator = L.LimbFirmware(
        seed=seed, faults=L.Faults(**asdict(sensor)), controller=L.paper_controller
    )
    c = CFirmware(core, seed=seed, faults=sensor)
    hosts = Host(emulator, between_ticks=True), Host(c, between_ticks=True)
    for host in hosts:
        host.run(0.1)  # the limb has booted and its sensor's samples are flowing
    return hosts


def on_a_millisecond_clock(message: Any) -> Any:
    """The core's clock counts milliseconds: HEARTBEAT_REPLY's time is whole ones."""
    if isinstance(message, L.HeartbeatReply):
        return replace(message, device_time_us=message.device_time_us // 1000 * 1000)
    return message


def assert_same_stream(python: Host, c: Host) -> None:
    """The two firmwares sent the same frames, field for field and in the same order."""
    ours = [(seq, on_a_millisecond_clock(m)) for seq, m in python.frames]
    theirs = c.frames
    for k, (a, b) in enumerate(zip(ours, theirs, strict=False)):
        assert a == b, f"frame {k} differs: emulator {a}, C core {b}"
    assert len(ours) == len(theirs) > 0
    assert python.decoder.stats.bad_frames == c.decoder.stats.bad_frames == 0


Script = Callable[[Host], None]


def session_stream(h: Host) -> None:
    h.run(0.2)
    h.send(L.Hello(1))
    h.run(1.0)


def refused_version_and_early_commands(h: Host) -> None:
    h.send(L.Pwm(10000, 0))
    h.run(0.01)
    h.send(L.Hello(2))
    h.run(0.05)
    h.send(L.Pwm(5000, 5000))
    h.run(0.2)


def pwm_watchdog_heartbeat(h: Host) -> None:
    h.send(L.Hello(1))
    h.send(L.Config(L.Param.WATCHDOG_MS, 100))
    for _ in range(5):
        h.send(L.Pwm(8000, 8000))
        h.run(0.05)
    h.run(0.2)  # silence: the watchdog trips
    for _ in range(3):
        h.send(L.Heartbeat())
        h.run(0.05)
    h.send(L.Pwm(1000, -3000))
    h.run(0.05)


def stop_and_afterwards(h: Host) -> None:
    h.send(L.Hello(1))
    h.send(L.Pwm(5000, 5000))
    h.run(0.02)
    h.send(L.Stop())
    h.run(0.2)
    h.send(L.Pwm(5000, 5000))
    h.run(0.02)


def session_timeout(h: Host) -> None:
    h.send(L.Hello(1))
    h.send(L.Config(L.Param.SESSION_TIMEOUT_MS, 300))
    h.send(L.Config(L.Param.WATCHDOG_MS, 10_000))
    h.send(L.Pwm(5000, 0))
    h.run(0.5)
    h.send(L.Heartbeat())
    h.run(0.05)


def config_checks_and_duty_limit(h: Host) -> None:
    h.send(L.Hello(1))
    for param, value in [(1, 5), (0x7F, 1), (3, 5000), (2, 20), (2, 5000), (6, 99), (4, 2000)]:
        h.send(L.Config(param, value))
        h.run(0.005)
    h.send(L.Pwm(9000, -100))
    h.run(0.3)
    h.send(L.Pwm(100, -100))
    h.run(0.2)


def old_and_repeated_frames(h: Host) -> None:
    h.send(L.Hello(1))
    h.send(L.Pwm(5000, 0), seq=10)
    h.send(L.Pwm(9000, 0), seq=9)
    h.send(L.Pwm(9000, 0), seq=10)
    h.send(L.Pwm(9000, 0), seq=10 + 0x8000)
    h.run(0.05)
    h.send(L.Heartbeat(), seq=11)
    h.run(0.05)


def bad_frames_and_disconnect(h: Host) -> None:
    h.send(L.Hello(1))
    h.raw(b"\x05\x01\x02\x00" + b"\x13" * 90 + b"\x00")
    h.run(0.05)
    h.send(L.Heartbeat())
    h.send(L.Pwm(5000, 5000))
    h.run(0.05)
    h.firmware.disconnected(h._when())
    h.run(0.05)


def reference_refusals(h: Host) -> None:
    h.send(L.Hello(1))
    h.send(L.Reference(-32768, 0))
    h.run(0.02)


SCRIPTS: dict[str, Script] = {
    "session-stream": session_stream,
    "refused-version-and-early-commands": refused_version_and_early_commands,
    "pwm-watchdog-heartbeat": pwm_watchdog_heartbeat,
    "stop": stop_and_afterwards,
    "session-timeout": session_timeout,
    "config-and-duty-limit": config_checks_and_duty_limit,
    "old-and-repeated-frames": old_and_repeated_frames,
    "bad-frames-and-disconnect": bad_frames_and_disconnect,
    "reference-refusals": reference_refusals,
}


@pytest.mark.parametrize("name", SCRIPTS)
def test_c_core_and_emulator_send_the_same_bytes(core: ctypes.CDLL, name: str) -> None:
    python, c = both(core)
    for host in (python, c):
        SCRIPTS[name](host)
    assert_same_stream(python, c)
    np.testing.assert_array_equal(python.firmware.applied, c.firmware.applied)
    assert python.firmware.session == c.firmware.session


@pytest.mark.parametrize(
    "faults",
    [{"sensor_fault_after_s": 0.3}, {"freeze_after_s": 0.3}, {"sensor_stop_after_s": 0.3}],
    ids=lambda f: next(iter(f)),
)
def test_sensor_faults_look_the_same_from_both(core: ctypes.CDLL, faults: dict[str, float]) -> None:
    """The fault times count from the host's HELLO and start over at each one (the
    emulator's documented behaviour, which the C board's faults follow): two connections,
    each well for 0.3 s and then faulty, the same stream from both."""
    python, c = both(core, seed=2, **faults)  # up for 0.1 s before the host connects
    marks = []
    for host in (python, c):
        for _ in range(2):
            host.send(L.Hello(1))
            host.send(L.Pwm(3000, -2000))
            well = telemetry(host.run(0.25))
            faulty = telemetry(host.run(0.15))[-5:]
            marks.append((well, faulty))
    assert_same_stream(python, c)
    for well, faulty in marks[2:]:  # the C core's, at each connection
        assert len(faulty) == 5
        if "sensor_fault_after_s" in faults:
            assert not any(t.flags & L.Status.SENSOR_FAULT for t in well)
            assert all(t.flags & L.Status.SENSOR_FAULT and t.yaw == -32768 for t in faulty)
        elif "freeze_after_s" in faults:
            assert len({(t.yaw, t.pitch) for t in well}) > 1
            assert len({(t.yaw, t.pitch) for t in faulty}) == 1
            assert len({t.device_time_us for t in faulty}) == 5
        else:
            assert not any(t.flags & L.Status.STALE for t in well)
            assert all(t.flags & L.Status.STALE for t in faulty)


class TieAvoider:
    """Sends a frame a millisecond later when it would arrive exactly a timeout after the
    frame that armed it. Frames arrive between ticks, so a tick never ties; two frames can.
    At a tie the emulator's float seconds decide by rounding noise (4.6025 − 4.2485 > 0.354
    is true in binary), the core's integer milliseconds exactly; neither is wrong."""

    def __init__(self, host: Host) -> None:
        self.host = host
        self.watchdog_ms, self.timeout_ms = 500, 3000
        self.last_command_ms: int | None = None
        self.last_frame_ms: int | None = None
        self.shifted = 0

    def send(self, message: Any, seq: int | None = None) -> None:
        now = round(self.host.t * 1000)
        since_command = None if self.last_command_ms is None else now - self.last_command_ms
        since_frame = None if self.last_frame_ms is None else now - self.last_frame_ms
        if since_command == self.watchdog_ms or since_frame == self.timeout_ms:
            self.host.run(STEP_S)
            self.shifted += 1
            now += 1
        self.host.send(message, seq)
        self.last_frame_ms = now
        if isinstance(message, L.Hello):
            self.watchdog_ms, self.timeout_ms = 500, 3000
        elif isinstance(message, L.Pwm):
            self.last_command_ms = now
        elif isinstance(message, L.Config):
            if message.param == L.Param.WATCHDOG_MS and 20 <= message.value <= 10_000:
                self.watchdog_ms = message.value
            elif message.param == L.Param.SESSION_TIMEOUT_MS and 100 <= message.value <= 60_000:
                self.timeout_ms = message.value


def test_a_long_random_session_agrees_frame_for_frame(core: ctypes.CDLL) -> None:
    """20 s of what a host does, drawn at random: PWM at varying rates with pauses past the
    watchdog, heartbeats, config changes, repeats and line noise."""
    rng = np.random.default_rng(7)
    plan: list[tuple[str, Any, float]] = []
    for _ in range(1500):
        kind = rng.choice(["pwm"] * 12 + ["beat", "config", "noise", "repeat", "pause"])
        if kind == "pwm":
            duty = rng.integers(-10000, 10001, 2)
            plan.append(("msg", L.Pwm(int(duty[0]), int(duty[1])), float(rng.integers(1, 30))))
        elif kind == "beat":
            plan.append(("msg", L.Heartbeat(), 5.0))
        elif kind == "config":
            # MAX_DUTY is left out: lowered while the coils are on, the C core cuts them at
            # once and the emulator only at the next command (a deliberate difference, below).
            param = int(rng.choice([1, 2, 6]))
            value = int(rng.integers(0, 12000))
            plan.append(("msg", L.Config(param, value), 3.0))
        elif kind == "noise":
            plan.append(("raw", bytes(rng.integers(0, 256, int(rng.integers(1, 40)))), 2.0))
        elif kind == "repeat":
            plan.append(("repeat", None, 1.0))
        else:
            plan.append(("pause", None, float(rng.integers(100, 600))))
    python, c = both(core, seed=3)
    for host in (python, c):
        ties = TieAvoider(host)
        host.send(L.Hello(1))
        for kind, item, wait_ms in plan:
            if kind == "msg":
                ties.send(item)
            elif kind == "raw":
                host.raw(item)
            elif kind == "repeat":
                ties.send(L.Pwm(10000, 10000), seq=host.seq - 1)
            host.run(wait_ms / 1000.0)
        assert ties.shifted > 0
    assert_same_stream(python, c)
    trips = c.firmware.stats.watchdog_trips
    assert trips == python.firmware.stats.watchdog_trips and trips > 3
    assert c.firmware.stats.rx_bad_frames == python.firmware.stats.rx_bad_frames > 10
    assert len(telemetry(c.received)) > 1000


def test_where_the_c_core_is_stricter_than_the_emulator(core: ctypes.CDLL) -> None:
    """Two deliberate differences, both the spec's words taken strictly: a lower MAX_DUTY
    acts at once, and HEARTBEAT_REPLY counts this session's bad frames and trips."""
    host = Host(CFirmware(core, seed=1))
    host.send(L.Hello(1))
    host.send(L.Pwm(9000, -6000))
    host.run(0.02)
    host.send(L.Config(L.Param.MAX_DUTY, 5000))
    frames = telemetry(host.run(0.02))
    assert (frames[-1].u1, frames[-1].u2) == (5000, -5000)
    assert frames[-1].flags & L.Status.DUTY_LIMITED
    host.raw(b"\x05\x01\x00")  # a bad frame in this session
    host.send(L.Hello(1))  # a new session
    host.send(L.Heartbeat())
    (reply,) = [m for m in host.run(0.01) if isinstance(m, L.HeartbeatReply)]
    assert reply.rx_bad_frames == 0 and host.firmware.stats.rx_bad_frames == 1


def test_both_cut_the_same_commands_for_the_thermal_budget(core: ctypes.CDLL) -> None:
    """A saturated push-pull from a host that stalls 0.35 s every 0.75 s (past its 250 ms
    watchdog), long enough for the limb's own budget to bite: the C core and the emulator
    cut the same commands, new and held, to the same duties, and trip the same watchdogs."""
    python, c = both(core, seed=4)
    for host in (python, c):
        host.send(L.Hello(1))
        host.send(L.Config(L.Param.WATCHDOG_MS, 250))
        while host.t < 26.0:
            for _ in range(40):  # 0.4 s of commands at 100 Hz, then the stall
                host.send(L.Pwm(10_000, -10_000))
                host.run(0.01)
            host.run(0.35)
    assert_same_stream(python, c)
    cuts = c.firmware.stats.thermal_cuts
    assert cuts == python.firmware.stats.thermal_cuts > 100
    assert c.firmware.stats.watchdog_trips == python.firmware.stats.watchdog_trips > 30
    limited = [t for t in telemetry(c.received) if t.flags & L.Status.DUTY_LIMITED]
    assert limited and min(t.u1 for t in limited) < 10_000
    assert all(t.u1 == -t.u2 for t in limited)  # cut as a whole, keeping its direction


# -- firmware-side control: the C core's controller against the host's ----------------------


MILD = (30.0, 20.0, 20.0)
"""Figure-eight amplitudes (yaw, pitch, degrees) and period (s): saturated now and then."""
HARD = (80.0, 60.0, 6.0)
"""Saturated nearly all the time: Hanus conditioning carries the trial."""


def reference_trial(
    fw: CFirmware, seconds: float, shape: tuple[float, float, float] = MILD
) -> list[ControlStep]:
    """A figure-eight streamed as REFERENCE at 10 Hz (the paper's arrangement); every control
    step the C core ran, as it ran it."""
    yaw, pitch, period = shape
    host = Host(fw)
    host.send(L.Hello(1))
    steps: list[ControlStep] = []
    seen = 0
    while host.t < seconds:
        phase = 2 * math.pi * host.t / period
        host.send(L.Reference.from_degrees(yaw * math.sin(phase), pitch * math.sin(2 * phase)))
        for _ in range(100):  # 100 ms at 1 ms steps
            host.run(STEP_S)
            count, step = fw.control_step()
            assert count - seen in (0, 1)  # never two steps between looks
            if count > seen:
                steps.append(step)
                seen = count
    assert telemetry(host.received)[-1].flags & L.Status.REFERENCE_MODE
    return steps


def host_agreement(steps: list[ControlStep], name: str, settings: ControllerSettings) -> float:
    """The host's controller over the same trial: the same references and measurements, told
    the same applied commands. The largest difference in the proposed command (duty)."""
    controller = make_controller(name, settings)
    worst = 0.0
    for step in steps:
        command = controller.compute(np.array(step.reference), np.array(step.measurement))
        worst = max(
            worst,
            float(np.max(np.abs(command.proposed - np.array(step.proposed)))),
            float(np.max(np.abs(command.unsaturated - np.array(step.unsaturated)))),
        )
        controller.update(np.array(step.applied) / 10_000.0)
    return worst


def quantised(duty: float) -> int:
    """The firmware's rule for a duty on the coils: 1/10000, half away from zero."""
    return int(math.copysign(math.floor(abs(duty) * 10_000 + 0.5), duty))


def check_trial(steps: list[ControlStep], seconds: float, saturation: tuple[float, float]) -> None:
    assert abs(len(steps) - seconds * 100) <= 5  # every sensor sample, at 100 Hz
    applied = np.array([list(s.applied) for s in steps])
    proposed = np.array([list(s.proposed) for s in steps])
    assert all(quantised(p) == a for p, a in zip(proposed.ravel(), applied.ravel(), strict=True))
    saturated = np.max(np.abs(proposed), axis=1) >= 1.0 - 1e-12
    print(f"saturated in {saturated.mean():.1%} of the steps")
    assert saturation[0] < saturated.mean() < saturation[1]


@pytest.mark.parametrize("shape", [MILD, HARD], ids=["mild", "hard"])
def test_firmware_controller_agrees_with_the_host_over_a_whole_trial(
    core: ctypes.CDLL, shape: tuple[float, float, float]
) -> None:
    seconds = 30.0
    steps = reference_trial(CFirmware(core, seed=5), seconds, shape)
    # Hanus conditioning at work, and (mild) linear stretches too
    check_trial(steps, seconds, (0.05, 0.5) if shape == MILD else (0.9, 1.0))
    worst = host_agreement(steps, "svd-hanus", ControllerSettings(kp=2.0, ki=1.5, rate_hz=100))
    print(f"svd-hanus, double: {len(steps)} steps, largest difference {worst:.3g}")
    assert worst <= 1e-6
    assert worst <= 1e-12  # in fact: double precision, the host's order of operations


def exported_build(
    tmp_path_factory: pytest.TempPathFactory, name: str, args: list[str], *options: str
) -> Path:
    """``daq export controller ARGS``, then the core built with that header."""
    from daq.cli import main

    folder = tmp_path_factory.mktemp(name)
    header = folder / "controller.h"
    main(["export", "controller", *args, "--out", str(header)])  # SystemExit only on failure
    assert header.exists()
    return build_firmware(
        folder / "build",
        f"-DFW_CONTROLLER={header}",
        "-DFW_SANITIZE=OFF",
        *options,
        targets=("daqfw_shared",),
    )


def test_an_exported_diag_pi_in_parallel_form_agrees_too(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    args = ["-c", "diag-pi", "--kp", "0.5", "--ki", "1.5", "--pi-form", "parallel"]
    args += ["--plant-units", "lab-mm", "--discretisation", "zoh"]
    lib = load_core(exported_build(tmp_path_factory, "diag", args))
    steps = reference_trial(CFirmware(lib, seed=6), 10.0)
    settings = ControllerSettings(
        kp=0.5, ki=1.5, pi_form="parallel", discretisation="zoh", plant=PlantModel(units="lab-mm")
    )
    worst = host_agreement(steps, "diag-pi", settings)
    print(f"diag-pi, lab-mm, parallel, zoh: {len(steps)} steps, largest difference {worst:.3g}")
    assert len(steps) >= 995 and worst <= 1e-12
    # and a wrong gain matrix would be caught: the host's si model does not match these steps
    assert host_agreement(steps, "diag-pi", ControllerSettings(kp=0.5, ki=1.5)) > 1e-3


def test_single_precision_controller_agreement(tmp_path_factory: pytest.TempPathFactory) -> None:
    """What float (the M4F's hardware FPU) would give: measured and stated, not the default."""
    lib = load_core(exported_build(tmp_path_factory, "f32", [], "-DFW_SINGLE_PRECISION=ON"))
    worst = {}
    for name, shape in (("mild", MILD), ("hard", HARD)):
        steps = reference_trial(CFirmware(lib, seed=5), 30.0, shape)
        worst[name] = host_agreement(steps, "svd-hanus", ControllerSettings())
        print(f"svd-hanus, float, {name}: {len(steps)} steps, largest {worst[name]:.3g}")
    assert all(1e-12 < w <= 1e-5 for w in worst.values())  # float's error, not double's


# -- the compiled firmware on a pty, in real time --------------------------------------------

DAQ_RUN_SERIAL = (PYTHON, "-m", "daq", "run", "-t", "figure8", "--driver", "serial", "--port")


StartLimb = Callable[..., tuple[subprocess.Popen[str], str]]


@pytest.fixture
def limb_process(firmware_build: Path) -> Iterator[StartLimb]:
    started: list[subprocess.Popen[str]] = []

    def start(*args: str) -> tuple[subprocess.Popen[str], str]:
        proc = subprocess.Popen(
            [str(firmware_build / "daq-limb"), "--python", PYTHON, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        started.append(proc)
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), proc.communicate(timeout=10)
        return proc, path

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


def wait_for_samples(out: Path, proc: subprocess.Popen[str], at_least: int = 1) -> None:
    deadline = time.monotonic() + 60
    while True:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        if out.exists():
            try:
                if len(daq.load(out)) >= at_least:
                    return
            except daq.DaqError:
                pass  # not even one chunk yet
        time.sleep(0.2)


@pytest.mark.slow
def test_a_ten_second_trial_against_the_compiled_firmware(
    limb_process: StartLimb, tmp_path: Path
) -> None:
    link = tmp_path / "limb"
    limb, pts = limb_process("--seed", "3", "--link", str(link))
    assert link.is_symlink() and os.path.realpath(link) == pts
    port = str(link)
    out = tmp_path / "trial.mcap"
    run = subprocess.run(
        [*DAQ_RUN_SERIAL, port, "-c", "svd-hanus", "-d", "10", "-q", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    frame = daq.load(out)
    outcome = frame.attrs["outcome"]
    assert outcome["exit_status"] == "success"
    assert 900 <= len(frame) <= 1000 and len(frame) + int(outcome["overruns"]) == 1000
    assert frame["u1"].abs().max() > 0.1  # the coils were driven
    events = {e["kind"]: e["message"] for e in frame.attrs["events"]}
    assert "limb firmware 1.0, protocol 1" in events["device"]
    assert "bad_frames=0 " in events["link-stats"]
    limb.send_signal(signal.SIGTERM)
    _, err = limb.communicate(timeout=10)
    assert limb.returncode == 0, err
    assert "sessions 1," in err and "stops 1," in err and "PWM at exit: off" in err
    assert "frames received 0 " not in err
    assert not link.exists() and not link.is_symlink()  # its link goes with it


def test_hard_endings_firmware_killed_and_host_killed(
    limb_process: StartLimb, tmp_path: Path
) -> None:
    """Both at once, each host against its own compiled limb: the firmware killed mid-trial
    (the run ends link-lost, its recording intact), and the host killed with the coils on
    (the firmware's watchdog switches them off)."""
    dying_limb, dying_port = limb_process()
    lasting_limb, lasting_port = limb_process()
    lost, killed = tmp_path / "lost.mcap", tmp_path / "killed.mcap"
    step = ("-t", "step", "--step-on", "0")  # coils driven from the first tick
    trials = {
        "lost": subprocess.Popen(
            [*DAQ_RUN_SERIAL, dying_port, "-d", "10", "--quiet", "--out", str(lost)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        ),
        "killed": subprocess.Popen(
            [*DAQ_RUN_SERIAL, lasting_port, *step, "-d", "30", "-q", "-o", str(killed)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        ),
    }
    try:
        wait_for_samples(lost, trials["lost"], at_least=100)
        wait_for_samples(killed, trials["killed"], at_least=50)
        dying_limb.kill()
        trials["killed"].kill()
        _, err = trials["lost"].communicate(timeout=30)
        trials["killed"].communicate(timeout=10)
    finally:
        for trial in trials.values():
            if trial.poll() is None:
                trial.kill()
                trial.communicate()

    # The firmware killed: link-lost, one clear line, the recording complete and loadable.
    assert trials["lost"].returncode == 1, err
    # A warning may come first: a host descheduled on a loaded machine stalls, and says so.
    lines = [line for line in err.splitlines() if line.strip()]
    assert all(line.startswith("warning: ") for line in lines[:-1]), err
    assert "Traceback" not in err
    assert lines[-1].startswith("error: trial ended early (link-lost)") and str(lost) in lines[-1]
    frame = daq.load(lost)
    assert frame.attrs["complete"] is True
    assert frame.attrs["outcome"]["exit_status"] == "link-lost"
    assert 100 <= len(frame) < 1000

    # The host killed: no STOP ever came; the watchdog tripped and the coils are off.
    assert trials["killed"].returncode == -signal.SIGKILL
    assert (daq.load(killed)["u1"].abs() > 0).any()  # the coils were on when the host died
    time.sleep(1.0)  # well past the 250 ms watchdog
    lasting_limb.send_signal(signal.SIGTERM)
    _, limb_err = lasting_limb.communicate(timeout=10)
    # At least the trip after the host died; a loaded machine may stall the host past the
    # watchdog mid-trial as well (the limb then resumes on the next command).
    trips = re.search(r"watchdog trips (\d+),", limb_err)
    assert trips is not None and int(trips.group(1)) >= 1, limb_err
    assert "stops 0," in limb_err, limb_err
    assert "PWM at exit: off" in limb_err


def test_firmware_side_control_over_the_pty_through_the_serial_driver(
    limb_process: StartLimb,
) -> None:
    """REFERENCE streamed at 10 Hz by daq's own serial driver: the compiled firmware's
    controller bends the limb towards it; closing sends STOP."""
    import asyncio

    from daq.core.clock import WallClock
    from daq.drivers import make_driver

    limb, port = limb_process("--seed", "4")

    async def main() -> tuple[float, float]:
        driver: Any = make_driver("serial", WallClock(), {"port": port})
        await driver.connect()
        start = (await driver.read()).yaw_deg
        for _ in range(30):  # 3 s of references, as the paper's host streamed them
            await driver.send_reference(20.0, -10.0)
            await asyncio.sleep(0.1)
        end = (await driver.read()).yaw_deg
        await driver.close()
        return start, end

    start, end = asyncio.run(main())
    print(f"yaw {start:.2f} -> {end:.2f} deg")
    assert end > start + 5.0  # towards +20° yaw, on the firmware's own commands
    limb.send_signal(signal.SIGTERM)
    _, err = limb.communicate(timeout=10)
    # 30 references, then the driver's closing PWM(0, 0) and STOP
    assert "commands 31," in err and "stops 1," in err and "watchdog trips 0," in err, err
    assert "PWM at exit: off" in err


def test_daq_limb_refuses_bad_options_in_one_line(firmware_build: Path, tmp_path: Path) -> None:
    precious = tmp_path / "precious.txt"
    precious.write_text("keep me")
    for args, words in [
        (["--link", str(precious)], f"--link {precious} exists and is not a symlink"),
        (["--seed", "x"], "--seed must be a whole number, got x"),
        (["--bogus", "1"], "unknown option --bogus"),
        (["--python", "/nonexistent/python"], "could not run /nonexistent/python"),
        (["--python", "/usr/bin/python3"], "/usr/bin/python3 cannot import"),
        (["--python", PYTHON, "--plant", str(tmp_path / "none.json")], "none.json"),
    ]:
        result = subprocess.run(
            [str(firmware_build / "daq-limb"), *args],
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        )
        assert result.returncode != 0 and result.stdout == "" and "Traceback" not in result.stderr
        errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and words in errors[0], result.stderr
    assert precious.read_text() == "keep me"
