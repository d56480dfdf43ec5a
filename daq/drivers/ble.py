"""A limb over Bluetooth LE: the link protocol's bytes through the Nordic UART Service.

The host (GATT central) writes frames *without response* to the NUS characteristic that
takes writes and subscribes to notifications on the one that notifies — found by their
properties, not their names, since Nordic's documents name RX and TX from either side.
Notifications land in a queue; ``read()`` drains it without waiting. Frames longer than
the link's write size are split (every version-1 frame fits the default 20 bytes). The
negotiated ATT MTU, and the connection interval where the backend exposes it (bleak's own
do not; the emulator does), are described and added to the recording's device event.

The disconnect callback marks the link lost: the next ``read()`` or ``send()`` raises
:class:`LinkLostError`, so the trial ends within a tick with ``link-lost``; the firmware
switches PWM off the moment the BLE link drops. Every ``BleakError`` (and the ``OSError``
of a machine without Bluetooth) becomes one of :mod:`daq.core.errors`.

The bleak backends are injected: :class:`BleDriver` takes ``client_backend`` and
``scanner_backend`` (bleak's own ``backend=``), and the registry's factory takes a
``backend`` option naming one of :data:`BACKENDS` — ``platform`` (the machine's Bluetooth)
or ``emulator``, the in-process emulated limb (:mod:`daq.emulator.ble`), so a trial can be
tried, and tested, without a radio. Nothing here reads the environment: the CLI maps
``DAQ_BLE_BACKEND`` to that option at its edge.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from bleak import BleakClient, BleakScanner
from bleak.backends.characteristic import BleakGATTCharacteristic
from bleak.backends.client import BaseBleakClient
from bleak.backends.device import BLEDevice
from bleak.backends.scanner import BaseBleakScanner
from bleak.exc import BleakDeviceNotFoundError, BleakError

from daq.core.clock import Clock, WallClock
from daq.core.errors import (
    ConfigError,
    DeviceNotFoundError,
    DriverError,
    LinkLostError,
    ProtocolError,
)
from daq.drivers.link import LinkDriver, LinkSettings
from daq.link import nus

log = logging.getLogger(__name__)

NUS_SERVICE = nus.SERVICE
WRITE_TIMEOUT_S = 0.5
QUEUE_LIMIT = 4096
"""Notifications held between two reads; beyond this new ones are dropped (and counted)."""

Backends = tuple[type[BaseBleakClient] | None, type[BaseBleakScanner] | None]


def _platform() -> Backends:
    return None, None


def _emulator(link: str | None = None) -> Backends:
    from daq.emulator.ble import default_air
    from daq.emulator.linklayer import LinkTiming

    return default_air(LinkTiming.parse(link)).backends()


BACKENDS: dict[str, Callable[[], Backends]] = {"platform": _platform, "emulator": _emulator}
"""The bleak backends by name, for the ``backend`` driver option."""


def backends(name: str, emulated_link: str | None = None) -> Backends:
    """The (client, scanner) backend classes called ``name`` (None, None: the platform's);
    ``emulated_link`` sets the emulator's link timing (``interval_ms=15,loss_rate=0.02``)."""
    if name not in BACKENDS:
        raise ConfigError(f"unknown BLE backend {name!r}; choose one of: {', '.join(BACKENDS)}")
    if name == "emulator":
        return _emulator(emulated_link)
    if emulated_link is not None:
        raise ConfigError("the emulated BLE link's settings need the emulator backend")
    return BACKENDS[name]()


def _bluetooth_error(action: str, exc: BaseException) -> DriverError:
    if isinstance(exc, BleakDeviceNotFoundError):
        return DeviceNotFoundError(f"{action}: no such BLE device ({exc})")
    if isinstance(exc, OSError) and not isinstance(exc, TimeoutError):
        return DriverError(f"{action}: Bluetooth is not available on this machine ({exc})")
    if isinstance(exc, TimeoutError):
        return DriverError(f"{action}: timed out")
    return DriverError(f"{action}: {exc or type(exc).__name__}")


class BleTransport:
    def __init__(
        self,
        *,
        address: str | None = None,
        name: str | None = None,
        scan_timeout_s: float = 5.0,
        connect_timeout_s: float = 10.0,
        client_backend: type[BaseBleakClient] | None = None,
        scanner_backend: type[BaseBleakScanner] | None = None,
    ) -> None:
        if (address is None) == (name is None):
            raise ConfigError("driver 'ble' needs exactly one of --address and --name")
        if address is not None and not address.strip():
            raise ConfigError("the BLE address is empty")
        if name is not None and not name.strip():
            raise ConfigError("the BLE device name is empty")
        self.address = address
        self.name = name
        self.scan_timeout_s = scan_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self._client_backend = client_backend
        self._scanner_backend = scanner_backend
        self.where = f"BLE device {address}" if address else f"BLE device named {name!r}"
        self._client: BleakClient | None = None
        self._write_char: BleakGATTCharacteristic | None = None
        self._notify_char: BleakGATTCharacteristic | None = None
        self._queue: asyncio.Queue[bytes] = asyncio.Queue(QUEUE_LIMIT)
        self._lost: str | None = None
        self._closing = False
        self.notifications = 0
        self.dropped_notifications = 0
        self.writes = 0
        self.att_mtu: int | None = None
        """The ATT MTU negotiated at connection (bleak reports it on every platform)."""
        self.connection_interval_ms: float | None = None
        """The connection interval, where the backend exposes it (bleak's own do not)."""

    async def _find(self) -> BLEDevice:
        scanner: dict[str, Any] = {}
        if self._scanner_backend is not None:
            scanner["backend"] = self._scanner_backend
        try:
            if self.address is not None:
                device = await BleakScanner.find_device_by_address(
                    self.address, timeout=self.scan_timeout_s, **scanner
                )
            else:
                assert self.name is not None
                device = await BleakScanner.find_device_by_name(
                    self.name, timeout=self.scan_timeout_s, **scanner
                )
        except (BleakError, OSError) as exc:
            raise _bluetooth_error(f"cannot scan for {self.where}", exc) from exc
        if device is None:
            raise DeviceNotFoundError(
                f"{self.where} not found within {self.scan_timeout_s:g} s: is the limb powered "
                "and advertising, and not connected to another host? (`daq scan` lists limbs)"
            )
        return device

    async def open(self) -> None:
        self._lost = None
        self._closing = False
        self._queue = asyncio.Queue(QUEUE_LIMIT)
        device = await self._find()
        if self.address is None:
            self.where = f"BLE device {device.address} ({self.name})"
        client = BleakClient(
            device,
            disconnected_callback=self._on_disconnect,
            timeout=self.connect_timeout_s,
            backend=self._client_backend,
        )
        try:
            await client.connect()
        except (TimeoutError, BleakError, OSError) as exc:
            raise _bluetooth_error(f"cannot connect to {self.where}", exc) from exc
        self._client = client
        self.att_mtu = client.mtu_size
        # BleakClient has no interval; a backend that knows it (the emulator) says so.
        self.connection_interval_ms = getattr(client._backend, "connection_interval_ms", None)
        try:
            await self._subscribe(client)
        except BaseException:
            await self.close()
            raise
        # Status, but never a line of its own before a failing handshake's one error line.
        log.debug("connected to %s: %s", self.where, self._settings())

    async def _subscribe(self, client: BleakClient) -> None:
        service = client.services.get_service(NUS_SERVICE)
        if service is None:
            raise ProtocolError(
                f"{self.where} has no Nordic UART Service: it is not a limb running daq firmware"
            )
        notify = [c for c in service.characteristics if "notify" in c.properties]
        write = [c for c in service.characteristics if "write-without-response" in c.properties]
        if not notify or not write:
            raise ProtocolError(
                f"{self.where}: its Nordic UART Service lacks a notifying or a "
                "write-without-response characteristic"
            )
        self._notify_char, self._write_char = notify[0], write[0]
        try:
            await client.start_notify(self._notify_char, self._on_notify)
        except (BleakError, OSError) as exc:
            raise _bluetooth_error(f"cannot subscribe to {self.where}", exc) from exc

    def _on_notify(self, _sender: BleakGATTCharacteristic, data: bytearray) -> None:
        self.notifications += 1
        try:
            self._queue.put_nowait(bytes(data))
        except asyncio.QueueFull:
            self.dropped_notifications += 1

    def _disconnected(self) -> str:
        return f"{self.where} disconnected (BLE link lost)"

    def _on_disconnect(self, _client: BleakClient) -> None:
        if not self._closing and self._lost is None:
            self._lost = self._disconnected()

    def receive(self) -> bytes:
        chunks = []
        while True:
            try:
                chunks.append(self._queue.get_nowait())
            except asyncio.QueueEmpty:
                break
        if chunks:
            return b"".join(chunks)
        if self._lost is not None:
            raise LinkLostError(self._lost)
        if self._client is None:
            raise LinkLostError(f"{self.where} is not connected")
        return b""

    async def write(self, data: bytes) -> None:
        client, char = self._client, self._write_char
        if self._lost is not None:
            raise LinkLostError(self._lost)
        if client is None or char is None:
            raise LinkLostError(f"{self.where} is not connected")
        size = max(char.max_write_without_response_size, 1)
        try:
            async with asyncio.timeout(WRITE_TIMEOUT_S):
                for start in range(0, len(data), size):
                    await client.write_gatt_char(char, data[start : start + size], response=False)
                    self.writes += 1
        except TimeoutError as exc:
            raise LinkLostError(
                f"{self.where}: a write took longer than {WRITE_TIMEOUT_S:g} s"
            ) from exc
        except (BleakError, OSError) as exc:
            if self._lost is None and not client.is_connected:
                # The link dropped and the write noticed before the disconnect callback ran.
                self._lost = self._disconnected()
            if self._lost is not None:
                raise LinkLostError(self._lost) from exc
            raise LinkLostError(f"{self.where}: write failed: {exc}") from exc

    async def close(self) -> None:
        client, self._client = self._client, None
        if client is None:
            return
        self._closing = True
        try:
            if client.is_connected and self._notify_char is not None:
                await client.stop_notify(self._notify_char)
        except (BleakError, OSError):
            pass  # disconnecting below stops notifications anyway
        try:
            await client.disconnect()
        except (BleakError, OSError) as exc:
            raise _bluetooth_error(f"disconnecting from {self.where}", exc) from exc

    def negotiated(self) -> str:
        """The link's negotiated settings, for the recording's device event."""
        return f"BLE link: {self._settings()}"

    def _settings(self) -> str:
        mtu, interval = self.att_mtu, self.connection_interval_ms
        return (
            f"ATT MTU {mtu} ({mtu - 3}-byte payloads)" if mtu is not None else "ATT MTU unknown"
        ) + (
            f", connection interval {interval:g} ms"
            if interval is not None
            else ", connection interval not exposed by this platform"
        )

    def counters(self) -> dict[str, int]:
        return {
            "notifications": self.notifications,
            "notifications_dropped": self.dropped_notifications,
            "writes": self.writes,
        }

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "ble",
            "address": self.address,
            "name": self.name,
            "service": NUS_SERVICE,
            "att_mtu": self.att_mtu,
            "connection_interval_ms": self.connection_interval_ms,
            "backend": (
                self._client_backend.__name__ if self._client_backend is not None else "platform"
            ),
        }


class BleDriver(LinkDriver):
    name = "ble"

    def __init__(
        self,
        *,
        address: str | None = None,
        name: str | None = None,
        settings: LinkSettings | None = None,
        client_backend: type[BaseBleakClient] | None = None,
        scanner_backend: type[BaseBleakScanner] | None = None,
        scan_timeout_s: float = 5.0,
        clock: Clock | None = None,
    ) -> None:
        super().__init__(
            BleTransport(
                address=address,
                name=name,
                client_backend=client_backend,
                scanner_backend=scanner_backend,
                scan_timeout_s=scan_timeout_s,
            ),
            settings,
            clock=clock if clock is not None else WallClock(),
        )


def build(clock: Clock, options: Mapping[str, Any], seed: int) -> BleDriver:
    """The registry's factory: ``address`` or ``name``, ``backend`` (:data:`BACKENDS`) and,
    for the emulator, ``emulated_link`` (its :class:`~daq.emulator.linklayer.LinkTiming`)."""
    backend = options.get("backend", "platform")
    if not isinstance(backend, str):
        raise ConfigError(f"the BLE backend must be a name, got {backend!r}")
    link = options.get("emulated_link")
    if link is not None and not isinstance(link, str):
        raise ConfigError(f"the emulated BLE link's settings must be text, got {link!r}")
    client_backend, scanner_backend = backends(backend, link)
    return BleDriver(
        address=options.get("address"),
        name=options.get("name"),
        client_backend=client_backend,
        scanner_backend=scanner_backend,
        clock=clock,
    )


@dataclass(frozen=True)
class FoundDevice:
    address: str
    name: str | None
    rssi: int
    limb: bool
    """It advertises the Nordic UART Service."""
    att_mtu: int | None = None
    """Negotiated on a connection (``scan(connect=True)``); None if not connected."""
    interval_ms: float | None = None
    """Likewise, where the platform exposes it."""


async def _negotiated(
    device: BLEDevice, client_backend: type[BaseBleakClient] | None
) -> tuple[int | None, float | None]:
    """Connect to ``device`` for its ATT MTU and connection interval, then disconnect."""
    client = BleakClient(device, backend=client_backend)
    try:
        await client.connect()
    except (TimeoutError, BleakError, OSError) as exc:
        raise _bluetooth_error(f"cannot connect to BLE device {device.address}", exc) from exc
    try:
        return client.mtu_size, getattr(client._backend, "connection_interval_ms", None)
    finally:
        try:
            await client.disconnect()
        except (BleakError, OSError) as exc:
            raise _bluetooth_error(f"disconnecting from {device.address}", exc) from exc


async def scan(
    timeout_s: float = 5.0,
    *,
    every_device: bool = False,
    scanner_backend: type[BaseBleakScanner] | None = None,
    client_backend: type[BaseBleakClient] | None = None,
    connect: bool = False,
) -> list[FoundDevice]:
    """Devices advertising the Nordic UART Service (or every device), strongest first;
    with ``connect``, each limb's negotiated ATT MTU and interval too."""
    options: dict[str, Any] = {}
    if scanner_backend is not None:
        options["backend"] = scanner_backend
    if not every_device:
        options["service_uuids"] = [NUS_SERVICE]
    try:
        seen = await BleakScanner.discover(timeout_s, return_adv=True, **options)
    except (BleakError, OSError) as exc:
        raise _bluetooth_error("cannot scan", exc) from exc
    found = []
    for device, adv in seen.values():
        limb = NUS_SERVICE in [u.lower() for u in adv.service_uuids]
        mtu, interval = (
            await _negotiated(device, client_backend) if connect and limb else (None, None)
        )
        found.append(
            FoundDevice(
                device.address, adv.local_name or device.name, adv.rssi, limb, mtu, interval
            )
        )
    return sorted(found, key=lambda d: -d.rssi)
