"""The host's side of the link protocol over any byte transport, as a :class:`Driver`.

A :class:`Transport` moves bytes (a serial port, a BLE Nordic UART Service, or the emulated
limb in memory: :class:`daq.emulator.memory.MemoryTransport`); a :class:`LinkDriver` speaks
the protocol over it: the HELLO handshake with its version check, the command watchdog's
setting, one PWM frame per tick, the telemetry stream turned into :class:`Measurement` s,
and a zero command and STOP on close. It never blocks the timing loop waiting for data:
``read()`` takes whatever bytes have arrived and returns the newest sample.

Every timeout (the handshake's, the link's, STOP's) runs on the injected :class:`Clock`, the
trial's own: the wall clock for a real limb, a virtual one for the in-memory emulator, so
tests of the whole protocol are deterministic under any load.

A limb that has gone quiet (no frame for ``link_timeout_s``) ends the trial, but the
host-to-limb direction may still work: the final zero and STOP are always tried, with a
short timeout. Only a transport that has failed outright (a port gone, a BLE disconnect)
gets nothing more.

Reconnect policy: ``connect()`` sends HELLO up to ``hello_attempts`` times (a limb that
has just been reset may miss the first); once the trial runs, a lost link is never
re-established behind the loop's back. The trial ends with exit status ``link-lost`` —
a gap of unknown length in a closed-loop trial makes its data incomparable — and the
limb's command watchdog has switched the coils off by then. The next trial connects afresh.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol

import numpy as np

from daq.core.clock import Clock, WallClock
from daq.core.errors import (
    ConfigError,
    DeviceNotFoundError,
    DriverError,
    LinkLostError,
    ProtocolError,
)
from daq.core.samples import Measurement, Vector
from daq.drivers.linkstats import LinkStats, TickTiming
from daq.link.framing import DELIMITER, Frame, FrameDecoder, SequenceTracker, encode_frame
from daq.link.messages import (
    DUTY_FULL_SCALE,
    PROTOCOL_VERSION,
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
    angle_from_wire,
)

POLL_S = 0.002
"""How often a waiting handshake looks for an answer."""

RECONNECT_POLICY = (
    "connect: HELLO up to hello_attempts times; during a trial: never reconnect, "
    "end with link-lost (the limb's watchdog switches the coils off)"
)


class Transport(Protocol):
    """Bytes to and from the limb. Errors are already :class:`DriverError` s."""

    where: str
    """What this is, for messages: ``serial port /dev/ttyACM0``, ``BLE device AA:…``."""

    async def open(self) -> None: ...

    def receive(self) -> bytes:
        """Every byte that has arrived since the last call; never waits.

        Raises :class:`LinkLostError` once the link has gone and nothing is left to read.
        """
        ...

    async def write(self, data: bytes) -> None: ...

    async def close(self) -> None:
        """Release the link; safe to call more than once and after a loss."""
        ...

    def describe(self) -> dict[str, Any]: ...

    # Optional: ``counters() -> dict[str, int]``, added to the closing link statistics;
    # ``negotiated() -> str``, the link's negotiated settings, added to the device event.


@dataclass(frozen=True)
class LinkSettings:
    watchdog_ms: int = 250
    """Asked of the limb at connect: no command for this long and it switches PWM off."""
    link_timeout_s: float = 0.5
    """No frame at all from the limb for this long during a trial: the link is lost."""
    hello_attempts: int = 3
    hello_timeout_s: float = 0.5
    """How long each HELLO (and each CONFIG) waits for its answer; both are sent up to
    ``hello_attempts`` times, so one lost frame never fails a connect."""
    first_sample_timeout_s: float = 1.0
    stop_timeout_s: float = 0.3
    """How long close() waits for the limb to acknowledge STOP (also after a lost link)."""
    max_frame_events: int = 10_000
    """Bad frames recorded one by one (about 150 bytes each); beyond this, only counted, so a
    wrong baud rate's flood of noise cannot swell a recording without bound."""

    def __post_init__(self) -> None:
        if not 20 <= self.watchdog_ms <= 10_000:
            raise ConfigError(f"watchdog_ms must be within 20..10000, got {self.watchdog_ms}")
        for name in (
            "link_timeout_s",
            "hello_timeout_s",
            "first_sample_timeout_s",
            "stop_timeout_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number of seconds, got {value!r}")
        if self.hello_attempts < 1:
            raise ConfigError("hello_attempts must be at least 1")


class LinkDriver:
    """A limb behind the link protocol over ``transport``, timed by ``clock``.

    Subclasses (serial, BLE) build their transport; any other transport, such as the
    in-memory emulator, is used by this class as it is.
    """

    name = "link"
    reports_applied = True
    """Each sample carries the duties on the coils, as the limb's TELEMETRY reports them."""

    def __init__(
        self,
        transport: Transport,
        settings: LinkSettings | None = None,
        *,
        clock: Clock | None = None,
    ) -> None:
        self.transport = transport
        self.settings = settings or LinkSettings()
        self.clock: Clock = clock if clock is not None else WallClock()
        self._monotonic = self.clock.now
        self.stats = LinkStats()
        self.device: HelloReply | None = None
        self.last_command: Vector | None = None
        """The last PWM command this driver tried to send (the loop's final zero included)."""
        self._decoder = FrameDecoder("device")
        self._rx_seq = SequenceTracker()
        self._tx_seq = 0
        self._events: list[tuple[str, str]] = []
        self._frame_events = 0
        self._latest: Measurement | None = None
        self._time_base_us = 0
        self._last_raw_us: int | None = None
        self._last_rx = 0.0
        self._session = False
        self._lost: str | None = None
        """Why the link counts as lost (the trial must end); None while it is up."""
        self._dead = False
        """The transport itself failed: nothing more can be sent."""
        self._connected = False
        self._closed = False
        self._hello_reply: HelloReply | None = None
        self._acks: dict[int, Ack] = {}
        self._heartbeats: dict[int, HeartbeatReply] = {}
        self._watchdog_flag = False
        self._limited_flag = False
        self.timing = TickTiming()
        self._new_samples = 0

    @property
    def command_hold_s(self) -> float:
        """The longest the limb drives its coils on one command with no newer one: its
        command watchdog, which acts at its next millisecond poll."""
        return (self.settings.watchdog_ms + 1) / 1000.0

    # -- the Driver interface -------------------------------------------------------------
    async def connect(self) -> None:
        await self.transport.open()
        self._connected = True
        self._closed = False
        try:
            await self._handshake()
        except BaseException:
            await self._close_transport()
            raise

    async def read(self) -> Measurement:
        self._pump()
        if self._lost is not None:
            raise LinkLostError(self._lost)
        now = self._monotonic()
        silent = now - self._last_rx
        if silent > self.settings.link_timeout_s:
            self._lost = (
                f"{self.transport.where}: no frame from the limb for {silent:.2f} s "
                f"(link timeout {self.settings.link_timeout_s:g} s)"
            )
            raise LinkLostError(self._lost)
        if self._latest is None:  # connect() waits for a first sample, so only if misused
            raise DriverError(f"{self.transport.where}: no sample yet; connect() first")
        self.timing.read(self._new_samples)
        self._new_samples = 0
        return self._latest

    async def send(self, command: Vector) -> None:
        u = np.asarray(command, dtype=float)
        self.last_command = u.copy()
        if not self._connected:
            raise DriverError(f"{self.transport.where}: not connected")
        if self._lost is not None:
            # The limb is quiet or out of session, but the bytes may still reach it: a zero
            # command is always worth trying; anything else would drive coils blind.
            if self._dead or u.any():
                raise LinkLostError(self._lost)
            await self._send(Pwm(0, 0))
            return
        await self._send(Pwm.from_duty(float(u[0]), float(u[1])))
        if self._latest is not None:
            self.timing.sent(self._monotonic(), self._latest.time_s)

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if not self._connected:
            return
        try:
            if self._session and not self._dead:
                await self._stop_limb(lost=self._lost is not None)
            elif self._lost is not None:
                self._event(
                    "link",
                    "link down at close: the limb switches the coils off itself (command "
                    f"watchdog {self.settings.watchdog_ms} ms; at once on a BLE disconnect)",
                )
        finally:
            self._report_frame_errors()
            if self.timing.ticks:
                self._event("link-timing", self.timing.line())
            counters = getattr(self.transport, "counters", None)
            self._event(
                "link-stats",
                self.stats.line(self._decoder.stats.breakdown(), counters() if counters else None),
            )
            await self._close_transport()

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "transport": self.transport.describe(),
            "protocol_version": PROTOCOL_VERSION,
            "link": asdict(self.settings),
            "command_hold_s": self.command_hold_s,
            "reconnect_policy": RECONNECT_POLICY,
        }

    def drain_events(self) -> list[tuple[str, str]]:
        """(kind, message) pairs for the recording, oldest first; the loop polls this."""
        self._report_frame_errors()
        events, self._events = self._events, []
        return events

    # -- beyond the Driver interface ------------------------------------------------------
    async def send_reference(self, yaw_deg: float, pitch_deg: float) -> None:
        """Firmware-side control: the limb runs its own controller towards these angles."""
        if self.device is None or not self.device.capabilities & Capability.REFERENCE:
            raise ProtocolError(f"the limb on {self.transport.where} has no firmware controller")
        if self._lost is not None:
            raise LinkLostError(self._lost)
        await self._send(Reference.from_degrees(yaw_deg, pitch_deg))

    # -- internals ------------------------------------------------------------------------
    def _event(self, kind: str, message: str) -> None:
        self._events.append((kind, message))

    def _report_frame_errors(self) -> None:
        for error in self._decoder.take_errors():
            self.stats.bad_frames += 1
            self._frame_events += 1
            if self._frame_events <= self.settings.max_frame_events:
                self._event("frame", error.describe())
            elif self._frame_events == self.settings.max_frame_events + 1:
                self._event("frame", "further bad frames are counted, not recorded one by one")

    async def _send(self, message: Message) -> int:
        seq = self._tx_seq
        self._tx_seq = (self._tx_seq + 1) % (1 << 16)
        try:
            await self.transport.write(encode_frame(message, seq))
        except LinkLostError as exc:
            self._lost, self._dead = str(exc), True
            raise
        self.stats.tx_frames += 1
        return seq

    def _pump(self) -> None:
        try:
            data = self.transport.receive()
        except LinkLostError as exc:
            self._lost, self._dead = str(exc), True
            raise
        if not data:
            return
        for frame in self._decoder.feed(data):
            self._handle(frame)

    def _handle(self, frame: Frame) -> None:
        message = frame.message
        if isinstance(message, HelloReply):
            self._hello_reply = message
            self._rx_seq.reset(frame.seq)
            self._last_rx = self._monotonic()
            self.stats.rx_frames += 1
            return
        if self._hello_reply is None:
            return  # left over from an earlier session: the session starts at HELLO_REPLY
        if not self._rx_seq.observe(frame.seq):
            self.stats.stale_frames = self._rx_seq.stale
            return
        self.stats.rx_frames += 1
        self.stats.lost_frames = self._rx_seq.lost
        self._last_rx = self._monotonic()
        if isinstance(message, Telemetry):
            self._telemetry(message)
        elif isinstance(message, Ack):
            self._acks[message.acked_seq] = message
            if message.result == Result.NOT_IN_SESSION and self._session and self._lost is None:
                # The limb restarted or timed the session out: it no longer takes commands.
                self._lost = (
                    f"{self.transport.where}: the limb has left the session (it restarted, or "
                    "timed it out) and refuses commands"
                )
        elif isinstance(message, HeartbeatReply):
            self._heartbeats[message.acked_seq] = message
            self.stats.device_rx_bad_frames = message.rx_bad_frames
            self.stats.device_watchdog_trips = message.watchdog_trips

    def _telemetry(self, t: Telemetry) -> None:
        status = t.status
        tripped = bool(status & Status.WATCHDOG)
        if tripped and not self._watchdog_flag:
            self.stats.watchdog_trips_seen += 1
            self._event(
                "link",
                "the limb's watchdog switched the coils off: no command reached it for "
                f"{self.settings.watchdog_ms} ms",
            )
        self._watchdog_flag = tripped
        limited = bool(status & Status.DUTY_LIMITED)
        if limited and not self._limited_flag:
            self.stats.duty_limited_seen += 1
            if self.stats.duty_limited_seen <= self.settings.max_frame_events:
                self._event(
                    "duty-limited",
                    f"the limb cut the command to ({t.u1 / DUTY_FULL_SCALE:.4f}, "
                    f"{t.u2 / DUTY_FULL_SCALE:.4f}) (its duty limit or thermal budget)",
                )
        self._limited_flag = limited
        if status & Status.RX_ERROR:
            self.stats.limb_rx_errors_seen += 1
            self._event("limb-rx-error", "the limb received a bad frame from the host")
        if self._last_raw_us is None:
            self._time_base_us = t.device_time_us
        else:
            # Signed step, so a repeated or slightly older time never looks like a wrap.
            step = (t.device_time_us - self._last_raw_us + (1 << 31)) % (1 << 32) - (1 << 31)
            self._time_base_us += step
        self._last_raw_us = t.device_time_us
        u1, u2 = t.u1 / DUTY_FULL_SCALE, t.u2 / DUTY_FULL_SCALE
        if status & Status.STALE:
            self.stats.stale_telemetry += 1
            if self._latest is not None:
                # Nothing new from the sensor: keep the sample and its sequence, not the duties.
                self._latest = replace(
                    self._latest, u1_applied=u1, u2_applied=u2, duty_limited=limited
                )
                return
        if status & Status.SENSOR_FAULT:
            yaw = pitch = float("nan")
        else:
            yaw, pitch = angle_from_wire(t.yaw), angle_from_wire(t.pitch)
        self._latest = Measurement(
            self._time_base_us * 1e-6, yaw, pitch, self._rx_seq.unwrapped, u1, u2, limited
        )
        self._new_samples += 1
        self.timing.arrived(self._monotonic(), self._latest.time_s)

    async def _wait_for(self, done: Callable[[], bool], timeout_s: float) -> bool:
        deadline = self._monotonic() + timeout_s
        while True:
            self._pump()
            if done():
                return True
            now = self._monotonic()
            if now >= deadline:
                return False
            await self.clock.sleep_until(min(now + POLL_S, deadline))

    async def _request(self, message: Message, replies: dict[int, Any], attempts: int = 1) -> Any:
        """Send ``message`` (up to ``attempts`` times) and wait for the reply keyed by the
        sequence number of any of the copies sent; None if none came."""
        sent: list[int] = []

        def answered() -> bool:
            return any(seq in replies for seq in sent)

        for _ in range(attempts):
            sent.append(await self._send(message))
            if await self._wait_for(answered, self.settings.hello_timeout_s):
                return next(replies.pop(seq) for seq in sent if seq in replies)
        return None

    async def _handshake(self) -> None:
        where, s = self.transport.where, self.settings
        self._hello_reply = None
        self._latest = None
        self._lost = None
        self._session = False
        self._decoder.reset()
        await self.transport.write(DELIMITER)  # ends any partial frame at the limb's receiver
        for _ in range(s.hello_attempts):
            await self._send(Hello(PROTOCOL_VERSION))
            if await self._wait_for(lambda: self._hello_reply is not None, s.hello_timeout_s):
                break
        reply = self._take_hello_reply()
        waited = s.hello_attempts * s.hello_timeout_s
        if reply is None:
            got = self._decoder.stats
            if got.bytes == 0:
                raise DeviceNotFoundError(
                    f"no limb answered on {where}: {s.hello_attempts} HELLOs in {waited:g} s "
                    "got no reply (is the limb powered and its firmware running, and is this "
                    "its port?)"
                )
            raise ProtocolError(
                f"{where} answers, but not in the daq link protocol: {got.bytes} bytes "
                f"and no valid HELLO_REPLY in {waited:g} s ({got.frames} good frames, "
                f"bad frames: {got.breakdown()}); is it running daq firmware, at the right "
                "baud rate?"
            )
        if reply.protocol_version != PROTOCOL_VERSION:
            raise ProtocolError(
                f"the limb on {where} speaks link protocol version {reply.protocol_version}; "
                f"this daq speaks version {PROTOCOL_VERSION}: update the firmware or daq so "
                "they match"
            )
        if not reply.capabilities & Capability.PWM:
            raise ProtocolError(f"the limb on {where} does not take PWM commands")
        self.device = reply
        self._session = True
        config = Config(Param.WATCHDOG_MS, s.watchdog_ms)
        ack = await self._request(config, self._acks, s.hello_attempts)
        if ack is None:
            raise DriverError(
                f"the limb on {where} did not acknowledge the watchdog setting: "
                f"{s.hello_attempts} CONFIGs in {waited:g} s got no answer (a link this slow "
                "or lossy cannot carry a trial)"
            )
        if ack.result != Result.OK:
            raise ProtocolError(
                f"the limb on {where} refused a {s.watchdog_ms} ms watchdog "
                f"({_result_name(ack.result)})"
            )
        sent_at = self._monotonic()
        beat = await self._request(Heartbeat(), self._heartbeats)
        if beat is not None:
            self.stats.round_trip_ms = (self._monotonic() - sent_at) * 1e3
        if not await self._wait_for(lambda: self._latest is not None, s.first_sample_timeout_s):
            raise DriverError(
                f"the limb on {where} answered but sent no sensor data within "
                f"{s.first_sample_timeout_s:g} s"
            )
        rtt = self.stats.round_trip_ms
        self.timing.restart()  # the trial's ticks start now
        self._new_samples = 0
        negotiated = getattr(self.transport, "negotiated", None)
        self._event(
            "device",
            f"limb firmware {reply.firmware_major}.{reply.firmware_minor}, protocol "
            f"{reply.protocol_version}, telemetry {reply.telemetry_hz} Hz, watchdog "
            f"{s.watchdog_ms} ms, round trip "
            + (f"{rtt:.1f} ms" if rtt is not None else "unmeasured")
            + (f"; {negotiated()}" if negotiated is not None else ""),
        )

    def _take_hello_reply(self) -> HelloReply | None:
        return self._hello_reply

    async def _stop_limb(self, *, lost: bool) -> None:
        """Zero, then the limb's counters, then STOP; a failure here is an event, not an error.

        After a lost link the heartbeat is skipped (nobody may answer it): zero and STOP go
        out anyway, and STOP's acknowledgement is awaited for ``stop_timeout_s`` only.
        """
        try:
            await self._send(Pwm(0, 0))
            if lost:
                self._event(
                    "link",
                    "link lost: sent the zero command and STOP anyway (the limb may still hear)",
                )
            else:
                beat = await self._request(Heartbeat(), self._heartbeats)
                if beat is None:
                    self._event("link", "the limb did not answer the closing heartbeat")
            seq = await self._send(Stop())
            acked = await self._wait_for(lambda: seq in self._acks, self.settings.stop_timeout_s)
            if acked and self._acks[seq].result == Result.OK:
                self._event("actuators", "the limb acknowledged STOP: PWM off")
            elif acked:
                self._event(
                    "link", f"the limb refused STOP ({_result_name(self._acks[seq].result)})"
                )
            else:
                self._event(
                    "link",
                    "the limb did not acknowledge STOP; its watchdog "
                    f"({self.settings.watchdog_ms} ms) switches the coils off",
                )
        except DriverError as exc:
            self._event("link", f"could not stop the limb at close: {exc}")
        self._session = False

    async def _close_transport(self) -> None:
        self._connected = False
        try:
            await self.transport.close()
        except DriverError as exc:
            self._event("link", f"closing {self.transport.where} failed: {exc}")


def _result_name(code: int) -> str:
    try:
        return Result(code).name
    except ValueError:
        return f"result {code}"


__all__ = [
    "RECONNECT_POLICY",
    "LinkDriver",
    "LinkSettings",
    "LinkStats",
    "MsgType",
    "TickTiming",
    "Transport",
]
