"""A limb on a serial port: the nRF52 development kit's USB bridge (115200 8N1 by default).

The port is opened by path (or by any pyserial URL, e.g. ``loop://``) or handed in already
built as a ``serial.SerialBase``. It is opened for exclusive use, so a second program on the
same port is told it is busy. Nothing blocks the timing loop: each tick reads whatever bytes
the OS has buffered, and writes go straight to the port's file descriptor without waiting
(pyserial's own write timeout can report a timeout after a complete write if the process was
descheduled, and with a zero timeout it spins on a full buffer). A frame the OS cannot take
yet is finished first on the next write, and a newer command replaces any older one still
waiting: commands are state, the latest wins. A port that takes nothing for
``STALLED_LIMIT_S`` (on the trial's clock) means the limb stopped reading. Every
``SerialException`` (and ``OSError``) becomes one of :mod:`daq.core.errors`.

Reconnect policy: see :mod:`daq.drivers.link` — HELLO is retried at connect, a link lost during
a trial ends it with ``link-lost``. A port that does not exist or is busy is not retried: it
needs a person.
"""

from __future__ import annotations

import errno
import io
import os
from collections.abc import Mapping
from typing import Any, Protocol, cast

import serial

from daq.core.clock import Clock, WallClock
from daq.core.errors import ConfigError, DeviceNotFoundError, DriverError, LinkLostError
from daq.drivers.link import LinkDriver, LinkSettings

DEFAULT_BAUDRATE = 115_200
WRITE_TIMEOUT_S = 1.0
"""pyserial's write timeout, used only for ports without a file descriptor (``socket://``)."""
STALLED_LIMIT_S = 1.0
"""The OS has taken no byte for this long: the limb is not reading its commands."""
READ_CHUNK = 4096


class _Port(Protocol):
    # What this driver uses of a pyserial port (SerialBase's stubs leave out open() and
    # reset_input_buffer(), which every concrete class has).
    is_open: bool
    timeout: float | None
    write_timeout: float | None

    def open(self) -> None: ...
    def close(self) -> None: ...
    def read(self, size: int = 1) -> bytes: ...
    def write(self, data: bytes, /) -> int | None: ...
    def reset_input_buffer(self) -> None: ...
    def fileno(self) -> int: ...


class SerialTransport:
    def __init__(
        self,
        port: str | serial.SerialBase,
        baudrate: int = DEFAULT_BAUDRATE,
        *,
        clock: Clock | None = None,
    ) -> None:
        if isinstance(port, str):
            if not port:
                raise ConfigError("the serial port path is empty")
            self._path = port
            self._given: _Port | None = None
        else:
            self._path = str(port.port if port.port is not None else port.name)
            self._given = cast(_Port, port)
        if isinstance(baudrate, bool) or not isinstance(baudrate, int) or baudrate <= 0:
            raise ConfigError(f"baud rate must be a positive whole number, got {baudrate!r}")
        self.baudrate = baudrate
        self.clock: Clock = clock if clock is not None else WallClock()
        self.where = f"serial port {self._path}"
        self._port: _Port | None = None
        self._fd: int | None = None
        self._unsent = b""
        self._stalled_since: float | None = None
        self.superseded = 0
        """Frames never sent because a newer one replaced them while the port was full."""

    async def open(self) -> None:
        if self._given is not None:
            port = self._given
            try:
                if not port.is_open:
                    port.open()
                port.timeout = 0
                port.write_timeout = WRITE_TIMEOUT_S
            except serial.SerialException as exc:
                raise _open_error(self._path, exc) from exc
        else:
            try:
                built = serial.serial_for_url(
                    self._path,
                    baudrate=self.baudrate,
                    bytesize=serial.EIGHTBITS,
                    parity=serial.PARITY_NONE,
                    stopbits=serial.STOPBITS_ONE,
                    timeout=0,
                    write_timeout=WRITE_TIMEOUT_S,
                    exclusive=True,
                )
            except (serial.SerialException, OSError) as exc:
                raise _open_error(self._path, exc) from exc
            except ValueError as exc:
                raise ConfigError(f"cannot use serial port {self._path}: {exc}") from exc
            port = cast(_Port, built)
        try:
            port.reset_input_buffer()  # telemetry left over from an earlier session
        except (serial.SerialException, OSError) as exc:
            raise DriverError(f"cannot use serial port {self._path}: {exc}") from exc
        self._port = port
        self._fd = _descriptor(port)
        self._unsent = b""
        self._stalled_since = None

    def receive(self) -> bytes:
        port = self._port
        if port is None:
            raise LinkLostError(f"{self.where} is not open")
        try:
            data = port.read(READ_CHUNK)
            while len(data) % READ_CHUNK == 0 and data:
                more = port.read(READ_CHUNK)
                if not more:
                    break
                data += more
        except (serial.SerialException, OSError) as exc:
            raise LinkLostError(f"{self.where} lost: {_reason(exc)}") from exc
        return bytes(data)

    async def write(self, data: bytes) -> None:
        port = self._port
        if port is None:
            raise LinkLostError(f"{self.where} is not open")
        if self._fd is None:
            try:
                port.write(data)
            except (serial.SerialException, OSError) as exc:
                raise LinkLostError(f"{self.where} lost: {_reason(exc)}") from exc
            return
        if self._unsent:
            self._unsent = self._unsent[self._write_fd(self._unsent) :]
            if self._unsent:
                self.superseded += 1  # still full: this frame is dropped, the next one tried
                self._check_stalled()
                return
        sent = self._write_fd(data)
        self._unsent = data[sent:]
        if self._unsent:
            self._check_stalled()
        else:
            self._stalled_since = None

    def _write_fd(self, data: bytes) -> int:
        assert self._fd is not None
        try:
            return os.write(self._fd, data)
        except BlockingIOError:
            return 0
        except OSError as exc:
            raise LinkLostError(f"{self.where} lost: {_reason(exc)}") from exc

    def _check_stalled(self) -> None:
        now = self.clock.now()
        if self._stalled_since is None:
            self._stalled_since = now
        elif now - self._stalled_since > STALLED_LIMIT_S:
            raise LinkLostError(
                f"{self.where}: the limb has stopped reading commands "
                f"(the port took nothing for {STALLED_LIMIT_S:g} s)"
            )

    async def close(self) -> None:
        port, self._port = self._port, None
        if port is None or port is self._given:
            return  # a port handed in stays open: its owner closes it
        try:
            port.close()
        except (serial.SerialException, OSError) as exc:
            raise DriverError(f"closing {self.where}: {_reason(exc)}") from exc

    def counters(self) -> dict[str, int]:
        return {"tx_superseded": self.superseded}

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "serial",
            "port": self._path,
            "baudrate": self.baudrate,
            "framing": "8N1",
            "provided": self._given is not None,
        }


def _descriptor(port: _Port) -> int | None:
    """The port's file descriptor, if it has one (a device; not ``loop://``)."""
    try:
        fd = port.fileno()
    except (AttributeError, io.UnsupportedOperation, serial.SerialException, OSError):
        return None
    if not isinstance(fd, int) or fd < 0:
        return None
    os.set_blocking(fd, False)
    return fd


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    text = str(exc)
    if "returned no data" in text:
        return "the device disconnected (it reports data ready but returns none)"
    return text or type(exc).__name__


def _open_error(path: str, exc: BaseException) -> DriverError:
    code = getattr(exc, "errno", None)
    if code == errno.ENOENT:
        return DeviceNotFoundError(
            f"serial port {path} does not exist: is the limb plugged in? "
            "(`daq emulate` makes an emulated one)"
        )
    if code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY):
        return DriverError(f"serial port {path} is busy: another program has it open")
    if code == errno.EACCES:
        return DriverError(
            f"permission denied opening serial port {path}: add your user to the port's group "
            "(often 'dialout')"
        )
    if code in (errno.ENXIO, errno.ENODEV):
        return DeviceNotFoundError(f"serial port {path} has no device behind it")
    return DriverError(f"cannot open serial port {path}: {_reason(exc)}")


class SerialDriver(LinkDriver):
    name = "serial"

    def __init__(
        self,
        port: str | serial.SerialBase,
        *,
        baudrate: int = DEFAULT_BAUDRATE,
        settings: LinkSettings | None = None,
        clock: Clock | None = None,
    ) -> None:
        clock = clock if clock is not None else WallClock()
        super().__init__(SerialTransport(port, baudrate, clock=clock), settings, clock=clock)


def build(clock: Clock, options: Mapping[str, Any], seed: int) -> SerialDriver:
    """The registry's factory: ``port`` (required) and ``baudrate``."""
    port = options.get("port")
    if not port:
        raise ConfigError(
            "driver 'serial' needs --port (e.g. /dev/ttyACM0; `daq emulate` prints one)"
        )
    return SerialDriver(str(port), baudrate=options.get("baudrate", DEFAULT_BAUDRATE), clock=clock)
