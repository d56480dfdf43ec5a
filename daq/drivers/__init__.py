"""Drivers by name: one factory, so the CLI, schedules and tests pick a limb the same way.

``sim`` (the default) needs no hardware and runs on a virtual clock; the others talk to
a limb and run on the wall clock.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from daq.core.clock import Clock
from daq.core.driver import Driver
from daq.core.errors import ConfigError
from daq.core.settings import driver_options


@dataclass(frozen=True)
class DriverKind:
    build: Callable[[Clock, Mapping[str, Any], int], Driver]
    """(clock, options, seed) -> driver."""
    realtime: bool
    """Talks to something outside this process, so it must run on the wall clock."""
    options: tuple[str, ...]
    """The options it accepts (the settings table's driver rows for it)."""
    summary: str


def _sim(clock: Clock, options: Mapping[str, Any], seed: int) -> Driver:
    from daq.drivers.sim import SimDriver
    from daq.sim.disturbance import Disturbance
    from daq.sim.faults import Faults
    from daq.sim.params import LimbParams

    plant = options.get("plant")
    params = LimbParams.load(plant) if plant else LimbParams()
    if options.get("plant_sample") is not None:
        from daq.sim.uncertainty import sample

        params = sample(params, _whole(options["plant_sample"], "plant_sample"))
    disturbance = Disturbance.parse(options.get("disturbance"), seed)
    return SimDriver(
        clock,
        params,
        seed=seed,
        faults=Faults.parse(options.get("faults")),
        disturbance=disturbance,
    )


def _whole(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be a whole number >= 0, got {value!r}")
    return value


def _replay(clock: Clock, options: Mapping[str, Any], seed: int) -> Driver:
    from daq.drivers.replay import ReplayDriver

    if "recording" not in options:
        raise ConfigError("driver 'replay' needs the recording to replay: --from REC.mcap")
    return ReplayDriver(clock, options["recording"])


def _serial(clock: Clock, options: Mapping[str, Any], seed: int) -> Driver:
    from daq.drivers import serial

    return serial.build(clock, options, seed)


def _ble(clock: Clock, options: Mapping[str, Any], seed: int) -> Driver:
    from daq.drivers import ble

    return ble.build(clock, options, seed)


DRIVERS: dict[str, DriverKind] = {
    "sim": DriverKind(
        _sim, realtime=False, options=driver_options("sim"), summary="simulated limb"
    ),
    "replay": DriverKind(
        _replay,
        realtime=False,
        options=driver_options("replay"),
        summary="a recording's measurements",
    ),
    "serial": DriverKind(
        _serial,
        realtime=True,
        options=driver_options("serial"),
        summary="a limb on a serial port (the nRF52 DK bridge; docs/protocol.md)",
    ),
    "ble": DriverKind(
        _ble,
        realtime=True,
        # The backend and the emulated link's timing come from the environment, at the
        # command line's edge (DAQ_BLE_BACKEND, DAQ_BLE_EMULATED_LINK), not from users' keys.
        options=(*driver_options("ble"), "backend", "emulated_link"),
        summary="a limb over BLE, Nordic UART Service (docs/protocol.md)",
    ),
}


def driver_kind(name: str) -> DriverKind:
    try:
        return DRIVERS[name]
    except KeyError:
        raise ConfigError(f"unknown driver {name!r}; choose one of: {', '.join(DRIVERS)}") from None


def make_driver(name: str, clock: Clock, options: Mapping[str, Any], seed: int = 0) -> Driver:
    kind = driver_kind(name)
    given = {key for key, value in options.items() if value is not None}
    unknown = sorted(given - set(kind.options))
    if unknown:
        raise ConfigError(f"driver {name!r} does not take option {unknown[0]!r}")
    return kind.build(clock, {k: v for k, v in options.items() if v is not None}, seed)


__all__ = ["DRIVERS", "Driver", "DriverKind", "driver_kind", "make_driver"]
