"""The emulated limb as a BLE peripheral, behind bleak's own API, with a BLE link's timing.

:class:`EmulatedAir` is a little radio world of :class:`EmulatedPeripheral` s. Its
:meth:`~EmulatedAir.backends` are a ``BaseBleakClient`` and a ``BaseBleakScanner``
subclass for bleak's ``backend=`` argument::

    client_backend, scanner_backend = air.backends()
    device = await BleakScanner.find_device_by_name("daq-limb-emu", backend=scanner_backend)
    client = BleakClient(device, backend=client_backend)

so everything above the backend — ``BleakClient``, ``BleakScanner``, characteristic lookup,
notification wrapping, the disconnect callback — is bleak's real code. The peripheral runs a
:class:`LimbFirmware` behind a GATT server with the Nordic UART Service: writes to the
write characteristic go to the firmware; the firmware's frames come back as notifications,
one frame per notification when it fits the ATT payload (MTU − 3), split otherwise.

Between the two sits a :class:`~daq.emulator.linklayer.Connection`, the link layer as BLE
paces it (:mod:`daq.emulator.linklayer`: connection events, packets per event, losses,
peripheral latency, supervision timeout).

The air runs on a :class:`~daq.core.clock.Clock`: the wall clock by default, or the trial's
:class:`~daq.core.clock.VirtualClock`, where the link runs its events up to the clock's time
whenever the event loop gives it a turn (a clock with ``yield_every=1`` gives it one every
tick), so trials over the emulated link are deterministic and run flat out.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any, ClassVar

from bleak.args import SizedBuffer
from bleak.backends.characteristic import BleakGATTCharacteristic
from bleak.backends.client import BaseBleakClient, NotifyCallback
from bleak.backends.descriptor import BleakGATTDescriptor
from bleak.backends.device import BLEDevice
from bleak.backends.scanner import AdvertisementData, AdvertisementDataCallback, BaseBleakScanner
from bleak.backends.service import BleakGATTService, BleakGATTServiceCollection
from bleak.exc import BleakDeviceNotFoundError, BleakError

from daq.core.clock import Clock, VirtualClock, WallClock
from daq.emulator.firmware import LimbFirmware
from daq.emulator.linklayer import ATT_HEADER
from daq.emulator.linklayer import Connection as Connection
from daq.emulator.linklayer import LinkTiming as LinkTiming
from daq.link import nus

NUS_SERVICE, NUS_WRITE, NUS_NOTIFY = nus.SERVICE, nus.WRITE, nus.NOTIFY
CCCD = "00002902-0000-1000-8000-00805f9b34fb"
DEFAULT_ADDRESS = "EE:00:00:00:DA:01"
DEFAULT_NAME = "daq-limb-emu"
STEP_S = 0.001
"""The peripheral firmware's main-loop period."""
ADVERTISING_INTERVAL_S = 0.1
DEFAULT_ATT_MTU = 23
"""Every BLE link starts at this ATT MTU; 20-byte payloads."""
LIMB_MTU = 247
"""The largest ATT MTU the limb accepts (a BL652 with its SoftDevice)."""


class EmulatedPeripheral:
    """A limb with a radio: advertises, accepts one central, serves the NUS."""

    def __init__(
        self,
        firmware: LimbFirmware | None = None,
        *,
        address: str = DEFAULT_ADDRESS,
        name: str = DEFAULT_NAME,
        rssi: int = -55,
        mtu: int = LIMB_MTU,
        advertise_nus: bool = True,
        has_nus: bool = True,
    ) -> None:
        self.firmware = firmware or LimbFirmware()
        self.address = address
        self.name = name
        self.rssi = rssi
        self.mtu = mtu
        """The largest ATT MTU this peripheral accepts."""
        self.advertise_nus = advertise_nus
        self.has_nus = has_nus
        self.write_delay_s = 0.0
        """Each write takes this long (a slow link)."""
        self.fail_writes_with: BleakError | None = None
        """Raise this from the next writes (a stack error)."""
        self.writes: list[tuple[int, bool]] = []
        """(length, with response) of every write that reached the firmware."""
        self.notifications: list[int] = []
        """Length of every notification the firmware queued."""
        self.connections = 0
        self.connection: Connection | None = None
        """The link to the connected central (the last one's, after a disconnect)."""
        self.clock: Clock = WallClock()
        self._boot = self.clock.now()
        self._client: EmulatedBleakClient | None = None

    def now(self) -> float:
        return self.clock.now() - self._boot

    def _use_clock(self, clock: Clock) -> None:
        self.clock = clock
        self._boot = clock.now()

    @property
    def payload_size(self) -> int:
        return (self.connection.att_mtu if self.connection else DEFAULT_ATT_MTU) - ATT_HEADER

    @property
    def connected(self) -> bool:
        return self._client is not None

    def drop_link(self) -> None:
        """The link drops (out of range, power loss of the radio): both sides are told."""
        client = self._client
        if client is not None:
            client._lose_link()

    def _attach(self, client: EmulatedBleakClient, timing: LinkTiming) -> Connection:
        if self._client is not None:
            raise BleakError(f"{self.address} is already connected to another central")
        self._client = client
        self.connections += 1
        # A mtu below 23 stands for a stack that reports less than a real link's minimum.
        mtu = min(timing.central_mtu, self.mtu)
        self.connection = Connection(timing, mtu, self.now())
        return self.connection

    def _detach(self, client: EmulatedBleakClient) -> None:
        if self._client is client:
            self._client = None
            self.firmware.disconnected(self.now())

    def _services(self) -> BleakGATTServiceCollection:
        services = BleakGATTServiceCollection()
        if not self.has_nus:
            services.add_service(BleakGATTService(None, 1, "0000180a-0000-1000-8000-00805f9b34fb"))
            return services
        service = BleakGATTService(None, 16, NUS_SERVICE)
        services.add_service(service)
        size: Callable[[], int] = lambda: self.payload_size  # noqa: E731
        services.add_characteristic(
            BleakGATTCharacteristic(
                None, 17, NUS_WRITE, ["write", "write-without-response"], size, service
            )
        )
        notify = BleakGATTCharacteristic(None, 19, NUS_NOTIFY, ["notify"], size, service)
        services.add_characteristic(notify)
        services.add_descriptor(BleakGATTDescriptor(None, 20, CCCD, notify))
        return services


class EmulatedAir:
    """The peripherals within reach, the link timing a central gets with them, the clock."""

    def __init__(
        self,
        *peripherals: EmulatedPeripheral,
        timing: LinkTiming | None = None,
        clock: Clock | None = None,
    ) -> None:
        self.timing = timing or LinkTiming()
        self.clock: Clock = clock if clock is not None else WallClock()
        self.peripherals: dict[str, EmulatedPeripheral] = {}
        for peripheral in peripherals:
            self.add(peripheral)

    def add(self, peripheral: EmulatedPeripheral) -> EmulatedPeripheral:
        peripheral._use_clock(self.clock)
        self.peripherals[peripheral.address.upper()] = peripheral
        return peripheral

    def find(self, address: str) -> EmulatedPeripheral | None:
        return self.peripherals.get(address.upper())

    def backends(self) -> tuple[type[EmulatedBleakClient], type[EmulatedBleakScanner]]:
        """Backend classes bound to this air, for ``BleakClient(backend=…)`` and the scanner."""
        client = type("EmulatedBleakClient", (EmulatedBleakClient,), {"air": self})
        scanner = type("EmulatedBleakScanner", (EmulatedBleakScanner,), {"air": self})
        return client, scanner


_DEFAULT_AIRS: dict[LinkTiming, EmulatedAir] = {}


def default_air(timing: LinkTiming | None = None) -> EmulatedAir:
    """The air ``DAQ_BLE_BACKEND=emulator`` uses: one limb, named ``daq-limb-emu``, on the
    wall clock; one air for each link timing asked for."""
    timing = timing or LinkTiming()
    if timing not in _DEFAULT_AIRS:
        _DEFAULT_AIRS[timing] = EmulatedAir(EmulatedPeripheral(), timing=timing)
    return _DEFAULT_AIRS[timing]


class EmulatedBleakScanner(BaseBleakScanner):
    air: ClassVar[EmulatedAir]

    def __init__(
        self,
        detection_callback: AdvertisementDataCallback | None,
        service_uuids: list[str] | None,
        scanning_mode: str = "active",
        **kwargs: Any,
    ) -> None:
        super().__init__(detection_callback, service_uuids)
        self._task: asyncio.Task[None] | None = None

    async def start(self) -> None:
        self.seen_devices = {}
        self._task = asyncio.create_task(self._advertisements())

    async def stop(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def _advertisements(self) -> None:
        while True:
            for key, peripheral in list(self.air.peripherals.items()):
                if peripheral.connected:
                    continue  # a connected peripheral stops advertising
                uuids = [NUS_SERVICE] if peripheral.advertise_nus else []
                advertisement = AdvertisementData(
                    local_name=peripheral.name,
                    manufacturer_data={},
                    service_data={},
                    service_uuids=uuids,
                    tx_power=None,
                    rssi=peripheral.rssi,
                    platform_data=(),
                )
                if not self.is_allowed_uuid(uuids):
                    continue
                device = self.create_or_update_device(
                    key, peripheral.address, peripheral.name, peripheral, advertisement
                )
                self.call_detection_callbacks(device, advertisement)
            await asyncio.sleep(ADVERTISING_INTERVAL_S)


class EmulatedBleakClient(BaseBleakClient):
    air: ClassVar[EmulatedAir]

    def __init__(self, address_or_ble_device: BLEDevice | str, **kwargs: Any) -> None:
        super().__init__(
            address_or_ble_device,
            disconnected_callback=kwargs.pop("disconnected_callback", None),
            timeout=kwargs.pop("timeout", 10.0),
        )
        self._peripheral: EmulatedPeripheral | None = None
        self._connection: Connection | None = None
        self._notify: dict[int, NotifyCallback] = {}
        self._task: asyncio.Task[None] | None = None
        self._firmware_s = 0.0

    @property
    def name(self) -> str:
        peripheral = self._peripheral or self.air.find(self.address)
        return peripheral.name if peripheral is not None else self.address

    @property
    def mtu_size(self) -> int:
        return self._connection.att_mtu if self._connection is not None else DEFAULT_ATT_MTU

    @property
    def connection_interval_ms(self) -> float | None:
        """The negotiated interval (bleak's platform backends do not expose it)."""
        return self._connection.timing.interval_ms if self._connection is not None else None

    @property
    def is_connected(self) -> bool:
        return self._peripheral is not None

    async def connect(self, pair: bool, **kwargs: Any) -> None:
        peripheral = self.air.find(self.address)
        if peripheral is None:
            raise BleakDeviceNotFoundError(
                self.address, f"Device with address {self.address} was not found."
            )
        self._connection = peripheral._attach(self, self.air.timing)
        self._peripheral = peripheral
        self._firmware_s = peripheral.now()
        self.services = peripheral._services()
        self._task = asyncio.create_task(self._serve(peripheral, self._connection))

    async def disconnect(self) -> None:
        self._end()

    def _end(self) -> bool:
        peripheral, self._peripheral = self._peripheral, None
        task, self._task = self._task, None
        if task is not None and task is not asyncio.current_task():
            task.cancel()
        self._notify.clear()
        if peripheral is None:
            return False
        peripheral._detach(self)
        return True

    def _lose_link(self) -> None:
        if self._end() and self._disconnected_callback is not None:
            # Real backends report a disconnect from the event loop, never inline.
            asyncio.get_running_loop().call_soon(self._disconnected_callback)

    async def pair(self, *args: Any, **kwargs: Any) -> None:
        return None

    async def unpair(self) -> None:
        return None

    def _connected_peripheral(self) -> EmulatedPeripheral:
        if self._peripheral is None:
            raise BleakError("Not connected")
        return self._peripheral

    async def read_gatt_char(
        self, characteristic: BleakGATTCharacteristic, *, use_cached: bool = False, **kwargs: Any
    ) -> bytearray:
        self._connected_peripheral()
        raise BleakError(f"characteristic {characteristic.uuid} cannot be read")

    async def read_gatt_descriptor(
        self, descriptor: BleakGATTDescriptor, *, use_cached: bool = False, **kwargs: Any
    ) -> bytearray:
        self._connected_peripheral()
        enabled = descriptor.characteristic_handle in self._notify
        return bytearray(b"\x01\x00" if enabled else b"\x00\x00")

    async def write_gatt_char(
        self, characteristic: BleakGATTCharacteristic, data: SizedBuffer, response: bool
    ) -> None:
        peripheral = self._connected_peripheral()
        connection = self._connection
        assert connection is not None
        if characteristic.uuid != NUS_WRITE:
            raise BleakError(f"characteristic {characteristic.uuid} does not take writes")
        payload = bytes(data)
        if peripheral.fail_writes_with is not None:
            raise peripheral.fail_writes_with
        if peripheral.write_delay_s:
            await asyncio.sleep(peripheral.write_delay_s)
        while self._peripheral is peripheral and connection.host_queue_full:
            await self.air.clock.sleep_until(self.air.clock.now() + STEP_S)
        if self._peripheral is not peripheral:
            raise BleakError("Not connected")
        now = peripheral.now()
        if response:
            # A write with response may be long (ATT's prepared writes); it is acknowledged
            # here at once, which is all the host ever asks of one.
            for start in range(0, len(payload), connection.payload_size):
                connection.write(payload[start : start + connection.payload_size], now)
            return
        connection.write(payload, now)

    async def write_gatt_descriptor(
        self, descriptor: BleakGATTDescriptor, data: SizedBuffer
    ) -> None:
        self._connected_peripheral()
        raise BleakError(f"descriptor {descriptor.uuid} cannot be written directly")

    async def start_notify(
        self, characteristic: BleakGATTCharacteristic, callback: NotifyCallback, **kwargs: Any
    ) -> None:
        self._connected_peripheral()
        if "notify" not in characteristic.properties:
            raise BleakError(f"characteristic {characteristic.uuid} does not notify")
        self._notify[characteristic.handle] = callback

    async def stop_notify(self, characteristic: BleakGATTCharacteristic) -> None:
        self._notify.pop(characteristic.handle, None)

    def _run_firmware(
        self, peripheral: EmulatedPeripheral, connection: Connection, to: float
    ) -> None:
        """The firmware's main loop up to ``to``: its frames go to the link's queue."""
        size = connection.payload_size
        t = self._firmware_s
        while t < to:
            t = min(t + STEP_S, to)
            for frame in peripheral.firmware.advance(t):
                for start in range(0, len(frame), size):
                    chunk = frame[start : start + size]
                    if connection.notify(chunk, t):
                        peripheral.notifications.append(len(chunk))
        self._firmware_s = max(t, self._firmware_s)

    def run_until(self, now: float) -> None:
        """Every connection event up to ``now`` (the peripheral's time), then the firmware."""
        peripheral, connection = self._peripheral, self._connection
        while peripheral is not None and connection is not None:
            if connection.next_event_s > now:
                self._run_firmware(peripheral, connection, now)
                return
            self._run_firmware(peripheral, connection, connection.next_event_s)
            at, to_limb, to_host = connection.run_event()
            for data in to_limb:
                peripheral.writes.append((len(data), False))
                peripheral.firmware.receive(data, at)
            for data in to_host:
                for callback in list(self._notify.values()):
                    callback(bytearray(data))
            if connection.dropped:
                self._lose_link()
                return

    async def _serve(self, peripheral: EmulatedPeripheral, connection: Connection) -> None:
        """The link while connected: on a virtual clock, at every turn of the event loop
        (the clock's time moves only when the host sleeps on it); else at each event."""
        virtual = isinstance(self.air.clock, VirtualClock)
        while self._peripheral is peripheral:
            self.run_until(peripheral.now())
            if virtual:
                await asyncio.sleep(0)
            else:
                # The firmware catches up in steps at the event, so sleep until it.
                await asyncio.sleep(max(connection.next_event_s - peripheral.now(), 0.0))
