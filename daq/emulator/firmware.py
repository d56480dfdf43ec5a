"""The limb's firmware, emulated: the simulated limb behind the link protocol.

:class:`LimbFirmware` plays the device's part of ``docs/protocol.md`` with no I/O of its
own: a transport hands it the bytes it receives (:meth:`LimbFirmware.receive`) and asks it
for the bytes to transmit (:meth:`LimbFirmware.advance`), with the time since boot. The pty
emulator (``daq emulate``) and the bleak backend both wrap this one class, so UART and BLE
behave alike.

Its safety duties are the firmware's:

* the command watchdog: no PWM or REFERENCE for ``WATCHDOG_MS`` and PWM goes off (and the
  WATCHDOG flag is set until the next command);
* a session that hears nothing at all for ``SESSION_TIMEOUT_MS`` ends, PWM off;
* PWM off on HELLO, on STOP and on a BLE disconnect;
* PWM off on every exit of the program that plays it (:meth:`LimbFirmware.power_off`);
* its own duty limit (``MAX_DUTY``);
* the per-coil thermal budget, by the C core's rules to the last integer
  (:class:`~daq.emulator.thermal.ThermalBins`): it survives HELLO, and cuts a command at
  once and a held one at each poll.

The watchdog and the session timeout act at their own time even when the emulator is run
less often than a board's millisecond loop (a host process that stalled with the emulator
in it): the coils go off when a polling board would have switched them off, not later.

Firmware-side control (REFERENCE) needs a control law, passed in as ``controller``; without
one the firmware offers host-side control only (HELLO_REPLY says so). The paper's law is
:func:`daq.emulator.control.paper_controller` — kept out of this module so that the
drivers, which may load this emulator, never depend on the ``controllers`` package.

:class:`~daq.emulator.faults.Faults` injects what real links and sensors do wrong, for
robustness tests.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from daq.core.samples import Measurement, Vector
from daq.emulator.faults import Faults
from daq.emulator.thermal import ThermalBins as ThermalBins
from daq.link.framing import FrameDecoder, SequenceTracker, encode_frame
from daq.link.messages import (
    ANGLE_INVALID,
    DUTY_FULL_SCALE,
    Ack,
    Capability,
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
    angle_to_wire,
)
from daq.sim.limb import SimulatedLimb
from daq.sim.params import LimbParams

FIRMWARE_VERSION = (1, 0)


class ControlCommand(Protocol):
    @property
    def proposed(self) -> Vector: ...


class FirmwareController(Protocol):
    """A control law as ``controllers`` shapes one: compute, then told what was applied."""

    def compute(self, reference: Vector, measurement: Vector) -> ControlCommand: ...

    def update(self, applied: Vector) -> None: ...


ControllerFactory = Callable[[float, float, float, float], FirmwareController]
"""(kp, ki, rate_hz, input_limit) -> a fresh controller."""

# CONFIG parameters: (lowest, highest, default).
PARAMS: dict[Param, tuple[int, int, int]] = {
    Param.WATCHDOG_MS: (20, 10_000, 500),
    Param.TELEMETRY_HZ: (1, 1000, 100),
    Param.MAX_DUTY: (0, DUTY_FULL_SCALE, DUTY_FULL_SCALE),
    Param.CONTROL_KP_MILLI: (0, 100_000, 2000),
    Param.CONTROL_KI_MILLI: (0, 100_000, 1500),
    Param.SESSION_TIMEOUT_MS: (100, 60_000, 3000),
}


def _millis(now: float) -> int:
    """A board's millisecond clock at ``now`` seconds since boot."""
    return math.floor(now * 1000 + 1e-6)


def _counts(u: Vector) -> tuple[int, int]:
    """Duties in 1/10000, half away from zero (the firmware's rule)."""
    return tuple(  # type: ignore[return-value]
        int(math.copysign(math.floor(abs(float(v)) * DUTY_FULL_SCALE + 0.5), float(v))) for v in u
    )


@dataclass
class FirmwareStats:
    rx_bytes: int = 0
    rx_frames: int = 0
    rx_bad_frames: int = 0
    tx_frames: int = 0
    corrupted: int = 0
    dropped: int = 0
    garbage_bursts: int = 0
    watchdog_trips: int = 0
    sessions: int = 0
    stops: int = 0
    session_timeouts: int = 0
    commands: int = 0
    duty_limited: int = 0
    """Commands cut by MAX_DUTY."""
    thermal_cuts: int = 0
    """Commands (new or held) cut by the thermal budget."""
    last_rx_error: str = ""
    kinds: dict[str, int] = field(default_factory=dict)

    def line(self) -> str:
        return (
            f"sessions {self.sessions}, frames received {self.rx_frames} "
            f"(bad {self.rx_bad_frames}), sent {self.tx_frames} (corrupted {self.corrupted}, "
            f"dropped {self.dropped}), watchdog trips {self.watchdog_trips}, "
            f"stops {self.stops}, session timeouts {self.session_timeouts}, "
            f"thermal cuts {self.thermal_cuts}"
        )


IDLE, PWM_MODE, REFERENCE_MODE = "idle", "pwm", "reference"


class LimbFirmware:
    """The device's side of the link protocol around a :class:`SimulatedLimb`."""

    def __init__(
        self,
        params: LimbParams | None = None,
        *,
        seed: int = 0,
        faults: Faults | None = None,
        controller: ControllerFactory | None = None,
    ) -> None:
        self.params = params or LimbParams()
        self._make_controller = controller
        self.capabilities = Capability.PWM | (
            Capability.REFERENCE if controller is not None else Capability.NONE
        )
        self.limb = SimulatedLimb(self.params, seed=seed)
        self.limb.reset(0.0)
        self.faults = faults or Faults()
        self.stats = FirmwareStats()
        self._rng = random.Random(self.faults.seed)
        self._decoder = FrameDecoder("host")
        self._rx_seq = SequenceTracker()
        self._tx_seq = 0
        self._outbox: deque[tuple[float, bytes]] = deque()
        self._config = {param: default for param, (_, _, default) in PARAMS.items()}
        self.session = False
        self.mode = IDLE
        self.applied: Vector = np.zeros(2)
        """The duties on the coils now (u1, u2)."""
        self._commanded = (0, 0)
        """The last command in 1/10000, after MAX_DUTY, before the thermal budget."""
        self.thermal = ThermalBins(0)
        self._flags = Status.NONE
        self._last_command_t = 0.0
        self._last_rx_t = 0.0
        self._now = 0.0
        self._last_sample_seq = self.limb.latest().sequence
        self._last_sample: Measurement = self.limb.latest()
        self._frozen: tuple[float, float] | None = None
        self._connected_at: float | None = None
        """When the host last said HELLO: the fault times count from here."""
        self._last_telemetry_t = 0.0
        self._decimate = 0
        self._rx_error_pending = False
        self._reference: tuple[float, float] = (0.0, 0.0)
        self._controller: FirmwareController | None = None
        self._next_garbage_t = self.faults.garbage_every_s or 0.0
        self._next_ascii_t = 0.0
        self._sensor_rate_hz = float(self.params.sensor.rate_hz)
        self.on_transmit: Callable[[bytes], None] | None = None
        """Optional tap on every frame as sent (tests)."""

    # -- what a transport calls -----------------------------------------------------------
    def receive(self, data: bytes, now: float) -> None:
        """Bytes from the host, at ``now`` seconds since boot."""
        self.advance_time(now)
        self.stats.rx_bytes += len(data)
        if self.faults.legacy_ascii:
            return
        frames = self._decoder.feed(data)
        errors = self._decoder.take_errors()
        if errors:
            self.stats.rx_bad_frames += len(errors)
            self.stats.last_rx_error = errors[-1].describe()
            self._rx_error_pending = True
        for frame in frames:
            self.stats.rx_frames += 1
            kind = frame.message.TYPE.name
            self.stats.kinds[kind] = self.stats.kinds.get(kind, 0) + 1
            self._handle(frame.seq, frame.message)

    def advance(self, now: float) -> list[bytes]:
        """Run to ``now`` and return the bytes due for transmission, frame by frame."""
        self.advance_time(now)
        if self.faults.legacy_ascii:
            return self._legacy(now)
        if self.session:
            self._stream_telemetry(now)
        if self.faults.garbage_every_s and now >= self._next_garbage_t:
            self._next_garbage_t = now + self.faults.garbage_every_s
            burst = bytes(self._rng.randrange(256) for _ in range(self._rng.randrange(1, 40)))
            self.stats.garbage_bursts += 1
            self._outbox.append((now + self.faults.latency_s, burst))
        due: list[bytes] = []
        while self._outbox and self._outbox[0][0] <= now:
            due.append(self._outbox.popleft()[1])
        if self._muted(now):
            return []
        return due

    def disconnected(self, now: float) -> None:
        """The BLE link dropped: PWM off at once, the session is over."""
        self.advance_time(now)
        self._off(now)
        self.session = False

    def power_off(self, now: float) -> bool:
        """The program playing this firmware exits: PWM off, as real firmware does on every
        exit path. True if the coils were driven until now."""
        self.advance_time(now)  # the watchdog acts first, if its time has come
        was_on = bool(np.any(self.applied != 0))
        self._off(now)
        self.session = False
        return was_on

    def advance_time(self, now: float) -> None:
        """Physics, the thermal budget, the watchdog and the session timeout up to ``now``."""
        if now < self._now:
            return  # time never runs backwards, even if a transport's clock jitters
        before = self._now
        if self.mode != IDLE:
            watchdog_s = self._config[Param.WATCHDOG_MS] / 1000.0
            if now - self._last_command_t > watchdog_s:
                self._at(self._due(before, now, self._last_command_t, Param.WATCHDOG_MS))
                self._off(self._now)
                self._flags |= Status.WATCHDOG
                self.stats.watchdog_trips += 1
        if self.session:
            timeout_s = self._config[Param.SESSION_TIMEOUT_MS] / 1000.0
            if now - self._last_rx_t > timeout_s:
                self._at(self._due(before, now, self._last_rx_t, Param.SESSION_TIMEOUT_MS))
                self._off(self._now)
                self.session = False
                self.stats.session_timeouts += 1
        self._at(now)

    def _due(self, before: float, now: float, since: float, timeout: Param) -> float:
        """When a board polling every millisecond would have seen ``timeout`` run out since
        ``since``: the first millisecond past it, within (before, now]."""
        due = (_millis(since) + self._config[timeout] + 1) / 1000.0
        return min(max(due, before), now)

    def _at(self, now: float) -> None:
        """Physics and the thermal budget up to ``now``, the coils as they are."""
        if now < self._now:
            return
        self._now = now
        self.limb.advance(now)
        now_ms = _millis(now)
        applied = _counts(self.applied)
        self.thermal.charge(applied, now_ms)
        if applied != (0, 0):
            allowed, cut = self.thermal.limit(self._commanded)
            if cut and allowed != applied:
                self.stats.thermal_cuts += 1
                self._flags |= Status.DUTY_LIMITED
                self.applied = np.array(allowed, dtype=float) / DUTY_FULL_SCALE
                self.limb.send(now, self.applied)

    @property
    def true_angles_deg(self) -> Vector:
        return self.limb.true_angles_deg

    @property
    def watchdog_ms(self) -> int:
        return self._config[Param.WATCHDOG_MS]

    # -- protocol -------------------------------------------------------------------------
    def _transmit(self, message: Message) -> None:
        frame = encode_frame(message, self._tx_seq)
        self._tx_seq = (self._tx_seq + 1) % (1 << 16)
        if self.faults.drop_rate and self._rng.random() < self.faults.drop_rate:
            self.stats.dropped += 1
            return
        if self.faults.corrupt_rate and self._rng.random() < self.faults.corrupt_rate:
            frame = self._corrupt(frame)
            self.stats.corrupted += 1
        self.stats.tx_frames += 1
        if self.on_transmit is not None:
            self.on_transmit(frame)
        self._outbox.append((self._now + self.faults.latency_s, frame))

    def _corrupt(self, frame: bytes) -> bytes:
        # One byte (never the delimiter) becomes another non-zero byte: exactly one bad frame.
        damaged = bytearray(frame)
        at = self._rng.randrange(len(frame) - 1)
        damaged[at] = self._rng.choice([v for v in range(1, 256) if v != frame[at]])
        return bytes(damaged)

    def _ack(self, seq: int, kind: MsgType, result: Result) -> None:
        self._transmit(Ack(seq, kind, result))

    def _handle(self, seq: int, message: Message) -> None:
        now = self._now
        if isinstance(message, Hello):
            self._hello(seq, message)
            return
        if not self.session:
            self._ack(seq, message.TYPE, Result.NOT_IN_SESSION)
            return
        if not self._rx_seq.observe(seq):
            return  # a repeat or an old frame: never let an old command override a new one
        self._last_rx_t = now
        if isinstance(message, Pwm):
            self.stats.commands += 1
            self._command(now)
            self.mode = PWM_MODE
            self._apply(now, np.array([message.u1, message.u2]) / DUTY_FULL_SCALE)
        elif isinstance(message, Reference):
            if self._make_controller is None:
                self._ack(seq, message.TYPE, Result.UNKNOWN_TYPE)  # no firmware control here
                return
            if ANGLE_INVALID in (message.yaw, message.pitch):
                self._ack(seq, message.TYPE, Result.BAD_VALUE)
                return
            self.stats.commands += 1
            self._command(now)
            if self.mode != REFERENCE_MODE:
                self._start_controller()
            self.mode = REFERENCE_MODE
            self._reference = (message.yaw / 32.0, message.pitch / 32.0)
        elif isinstance(message, Heartbeat):
            self._transmit(
                HeartbeatReply(
                    seq,
                    _device_us(now),
                    min(self.stats.rx_bad_frames, 0xFFFF),
                    min(self.stats.watchdog_trips, 0xFFFF),
                )
            )
        elif isinstance(message, Stop):
            self._off(now)
            self.stats.stops += 1
            self._ack(seq, message.TYPE, Result.OK)
            self.session = False
        elif isinstance(message, Config):
            self._ack(seq, message.TYPE, self._configure(message))

    def _hello(self, seq: int, hello: Hello) -> None:
        now = self._now
        self._off(now)
        self._tx_seq = 0
        version = self.faults.protocol_version
        self._connected_at = now
        self._frozen = None
        if hello.protocol_version == version:
            self.session = True
            self.stats.sessions += 1
            self._config = {param: default for param, (_, _, default) in PARAMS.items()}
            self._rx_seq.reset(seq)
            self._last_rx_t = now
            self._flags = Status.NONE
            self._last_telemetry_t = now
            self._last_sample = self.limb.latest()
        else:
            self.session = False
        self._transmit(
            HelloReply(
                version,
                FIRMWARE_VERSION[0],
                FIRMWARE_VERSION[1],
                self.capabilities,
                round(min(self._config[Param.TELEMETRY_HZ], self._sensor_rate_hz)),
                self._config[Param.WATCHDOG_MS],
            )
        )

    def _configure(self, config: Config) -> Result:
        try:
            param = Param(config.param)
        except ValueError:
            return Result.UNKNOWN_PARAM
        low, high, _ = PARAMS[param]
        if not low <= config.value <= high:
            return Result.BAD_VALUE
        self._config[param] = config.value
        if param in (Param.CONTROL_KP_MILLI, Param.CONTROL_KI_MILLI) and self._controller:
            self._start_controller()
        return Result.OK

    def _command(self, now: float) -> None:
        self._last_command_t = now
        self._flags &= ~Status.WATCHDOG

    def _apply(self, now: float, u: Vector) -> None:
        """MAX_DUTY, then the thermal budget; DUTY_LIMITED if either cut."""
        limit = self._config[Param.MAX_DUTY] / DUTY_FULL_SCALE
        clipped = np.clip(u, -limit, limit)
        limited = bool(np.any(clipped != u))
        if limited:
            self.stats.duty_limited += 1
        self._commanded = _counts(clipped)
        allowed, cut = self.thermal.limit(self._commanded)
        if cut:
            self.stats.thermal_cuts += 1
            limited = True
            clipped = np.array(allowed, dtype=float) / DUTY_FULL_SCALE
        if limited:
            self._flags |= Status.DUTY_LIMITED
        else:
            self._flags &= ~Status.DUTY_LIMITED
        self.applied = clipped
        self.limb.send(now, clipped)

    def _off(self, now: float) -> None:
        self.mode = IDLE
        self._controller = None
        self._commanded = (0, 0)
        if np.any(self.applied != 0):
            self.applied = np.zeros(2)
            self.limb.send(now, self.applied)

    def _start_controller(self) -> None:
        assert self._make_controller is not None
        self._controller = self._make_controller(
            self._config[Param.CONTROL_KP_MILLI] / 1000.0,
            self._config[Param.CONTROL_KI_MILLI] / 1000.0,
            self._sensor_rate_hz,
            self._config[Param.MAX_DUTY] / DUTY_FULL_SCALE or 1e-6,
        )

    # -- the sensor and telemetry ---------------------------------------------------------
    def _sample(self, now: float) -> tuple[Measurement, bool]:
        """The newest sensor sample after faults, and whether it is new."""
        f = self.faults
        sample = self.limb.latest()
        fresh = sample.sequence != self._last_sample_seq
        if fresh:
            self._last_sample_seq = sample.sequence
        if self._after(f.sensor_stop_after_s, now):
            return self._last_sample, False
        if self._after(f.freeze_after_s, now):
            if self._frozen is None:
                self._frozen = (self._last_sample.yaw_deg, self._last_sample.pitch_deg)
            sample = Measurement(sample.time_s, *self._frozen, sample.sequence)
        if self._after(f.sensor_fault_after_s, now):
            sample = Measurement(sample.time_s, float("nan"), float("nan"), sample.sequence)
        if fresh:
            self._last_sample = sample
        return sample, fresh

    def _stream_telemetry(self, now: float) -> None:
        sample, fresh = self._sample(now)
        if fresh and self.mode == REFERENCE_MODE and self._controller is not None:
            self._firmware_control(now, sample)
        rate = min(self._config[Param.TELEMETRY_HZ], self._sensor_rate_hz)
        if fresh:
            self._decimate += 1
            if self._decimate < self._sensor_rate_hz / rate - 1e-9:
                return
            self._decimate = 0
            self._send_telemetry(sample, sample.time_s, Status.NONE)
        elif now - self._last_telemetry_t >= 2.0 / rate - 1e-9:
            # Nothing new for two periods: say so, repeating the last sample and its time.
            # Exactly two periods count, whatever binary rounding says (0.42 - 0.40 < 0.02).
            self._send_telemetry(self._last_sample, self._last_sample.time_s, Status.STALE)

    def _send_telemetry(self, sample: Measurement, time_s: float, extra: Status) -> None:
        flags = self._flags | extra
        if self.mode == PWM_MODE:
            flags |= Status.PWM_MODE
        elif self.mode == REFERENCE_MODE:
            flags |= Status.REFERENCE_MODE
        if self._rx_error_pending:
            flags |= Status.RX_ERROR
            self._rx_error_pending = False
        yaw, pitch = angle_to_wire(sample.yaw_deg), angle_to_wire(sample.pitch_deg)
        if ANGLE_INVALID in (yaw, pitch):
            flags |= Status.SENSOR_FAULT
            yaw = pitch = ANGLE_INVALID
        u1, u2 = (round(float(v) * DUTY_FULL_SCALE) for v in self.applied)
        self._transmit(Telemetry(_device_us(time_s), yaw, pitch, u1, u2, int(flags)))
        self._last_telemetry_t = self._now

    def _firmware_control(self, now: float, sample: Measurement) -> None:
        measured = sample.vector()
        if not np.all(np.isfinite(measured)):
            self._off(now)  # no control on a broken sensor
            return
        controller = self._controller
        assert controller is not None
        command = controller.compute(np.array(self._reference), measured)
        self._apply(now, np.asarray(command.proposed, dtype=float))
        controller.update(self.applied)

    def _after(self, delay_s: float | None, now: float) -> bool:
        """Whether a fault set to start ``delay_s`` after the host's connection is on."""
        if delay_s is None or self._connected_at is None:
            return False
        return now >= self._connected_at + delay_s

    def _muted(self, now: float) -> bool:
        return self._after(self.faults.mute_after_s, now)

    def _legacy(self, now: float) -> list[bytes]:
        if now < self._next_ascii_t:
            return []
        self._next_ascii_t = now + 0.1
        sample = self.limb.latest()
        return [f"{sample.yaw_deg:.2f},{sample.pitch_deg:.2f}\n".encode()]


def _device_us(time_s: float) -> int:
    return round(time_s * 1e6) & 0xFFFFFFFF
