"""The emulated limb as a BLE peripheral, behind bleak's own API.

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
"""

from __future__ import annotations

import asyncio
import contextlib
import time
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

from daq.emulator.firmware import LimbFirmware
from daq.link import nus

NUS_SERVICE, NUS_WRITE, NUS_NOTIFY = nus.SERVICE, nus.WRITE, nus.NOTIFY
CCCD = "00002902-0000-1000-8000-00805f9b34fb"
DEFAULT_ADDRESS = "EE:00:00:00:DA:01"
DEFAULT_NAME = "daq-limb-emu"
STEP_S = 0.002
"""How often the peripheral's firmware runs while connected."""
ADVERTISING_INTERVAL_S = 0.1


class EmulatedPeripheral:
    """A limb with a radio: advertises, accepts one central, serves the NUS."""

    def __init__(
        self,
        firmware: LimbFirmware | None = None,
        *,
        address: str = DEFAULT_ADDRESS,
        name: str = DEFAULT_NAME,
        rssi: int = -55,
        mtu: int = 23,
        advertise_nus: bool = True,
        has_nus: bool = True,
    ) -> None:
        self.firmware = firmware or LimbFirmware()
        self.address = address
        self.name = name
        self.rssi = rssi
        self.mtu = mtu
        self.advertise_nus = advertise_nus
        self.has_nus = has_nus
        self.write_delay_s = 0.0
        """Each write takes this long (a slow link)."""
        self.fail_writes_with: BleakError | None = None
        """Raise this from the next writes (a stack error)."""
        self.writes: list[tuple[int, bool]] = []
        """(length, with response) of every write received."""
        self.notifications: list[int] = []
        """Length of every notification sent."""
        self.connections = 0
        self._client: EmulatedBleakClient | None = None
        self._boot = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._boot

    @property
    def payload_size(self) -> int:
        return self.mtu - 3

    @property
    def connected(self) -> bool:
        return self._client is not None

    def drop_link(self) -> None:
        """The link drops (out of range, power loss of the radio): both sides are told."""
        client = self._client
        if client is not None:
            client._lose_link()

    def _attach(self, client: EmulatedBleakClient) -> None:
        if self._client is not None:
            raise BleakError(f"{self.address} is already connected to another central")
        self._client = client
        self.connections += 1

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
    """The peripherals within reach, and the bleak backends that see them."""

    def __init__(self, *peripherals: EmulatedPeripheral) -> None:
        self.peripherals: dict[str, EmulatedPeripheral] = {}
        for peripheral in peripherals:
            self.add(peripheral)

    def add(self, peripheral: EmulatedPeripheral) -> EmulatedPeripheral:
        self.peripherals[peripheral.address.upper()] = peripheral
        return peripheral

    def find(self, address: str) -> EmulatedPeripheral | None:
        return self.peripherals.get(address.upper())

    def backends(self) -> tuple[type[EmulatedBleakClient], type[EmulatedBleakScanner]]:
        """Backend classes bound to this air, for ``BleakClient(backend=…)`` and the scanner."""
        client = type("EmulatedBleakClient", (EmulatedBleakClient,), {"air": self})
        scanner = type("EmulatedBleakScanner", (EmulatedBleakScanner,), {"air": self})
        return client, scanner


_DEFAULT_AIR: EmulatedAir | None = None


def default_air() -> EmulatedAir:
    """The air ``DAQ_BLE_BACKEND=emulator`` uses: one limb, named ``daq-limb-emu``."""
    global _DEFAULT_AIR
    if _DEFAULT_AIR is None:
        _DEFAULT_AIR = EmulatedAir(EmulatedPeripheral())
    return _DEFAULT_AIR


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
        self._notify: dict[int, NotifyCallback] = {}
        self._task: asyncio.Task[None] | None = None

    @property
    def name(self) -> str:
        peripheral = self._peripheral or self.air.find(self.address)
        return peripheral.name if peripheral is not None else self.address

    @property
    def mtu_size(self) -> int:
        return self._peripheral.mtu if self._peripheral is not None else 23

    @property
    def is_connected(self) -> bool:
        return self._peripheral is not None

    async def connect(self, pair: bool, **kwargs: Any) -> None:
        peripheral = self.air.find(self.address)
        if peripheral is None:
            raise BleakDeviceNotFoundError(
                self.address, f"Device with address {self.address} was not found."
            )
        peripheral._attach(self)
        self._peripheral = peripheral
        self.services = peripheral._services()
        self._task = asyncio.create_task(self._serve(peripheral))

    async def disconnect(self) -> None:
        self._end()

    def _end(self) -> bool:
        peripheral, self._peripheral = self._peripheral, None
        task, self._task = self._task, None
        if task is not None:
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
        if characteristic.uuid != NUS_WRITE:
            raise BleakError(f"characteristic {characteristic.uuid} does not take writes")
        payload = bytes(data)
        if not response and len(payload) > peripheral.payload_size:
            raise BleakError(
                f"a write without response of {len(payload)} bytes exceeds "
                f"{peripheral.payload_size} bytes"
            )
        if peripheral.fail_writes_with is not None:
            raise peripheral.fail_writes_with
        if peripheral.write_delay_s:
            await asyncio.sleep(peripheral.write_delay_s)
            if self._peripheral is not peripheral:
                raise BleakError("Not connected")
        peripheral.writes.append((len(payload), response))
        peripheral.firmware.receive(payload, peripheral.now())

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

    async def _serve(self, peripheral: EmulatedPeripheral) -> None:
        """The peripheral's main loop while connected: run the firmware, notify its frames."""
        size = peripheral.payload_size
        while True:
            for frame in peripheral.firmware.advance(peripheral.now()):
                for callback in list(self._notify.values()):
                    for start in range(0, len(frame), size):
                        chunk = frame[start : start + size]
                        peripheral.notifications.append(len(chunk))
                        callback(bytearray(chunk))
            await asyncio.sleep(STEP_S)
