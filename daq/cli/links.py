"""``daq scan`` (limbs in BLE range) and ``daq emulate`` (an emulated limb on a pty).

``DAQ_BLE_BACKEND`` is read here, at the CLI's edge, and nowhere below it:
:func:`ble_backend_from_environment` turns it into the BLE driver's ``backend`` option.
"""

from __future__ import annotations

import math
import os
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Annotated

import typer

from daq.errors import ConfigError

FAULTS = "Faults to inject"
BLE_BACKEND_ENV = "DAQ_BLE_BACKEND"
MAX_LATENCY_MS = 60_000.0


def ble_backend_from_environment() -> str | None:
    """``DAQ_BLE_BACKEND`` as the BLE driver's ``backend`` option (None when unset)."""
    from daq.drivers.ble import BACKENDS

    choice = os.environ.get(BLE_BACKEND_ENV, "").strip()
    if not choice:
        return None
    if choice not in BACKENDS:
        raise ConfigError(
            f"{BLE_BACKEND_ENV} must be one of {', '.join(BACKENDS)} or unset, got {choice!r}"
        )
    return choice


def ble_driver_options(driver: str | None) -> dict[str, str]:
    """The driver options the environment adds for ``driver`` (only ever for ``ble``)."""
    backend = ble_backend_from_environment() if driver == "ble" else None
    return {"backend": backend} if backend is not None else {}


def scan(
    timeout: Annotated[float, typer.Option(help="Seconds to listen for advertisements.")] = 5.0,
    every_device: Annotated[
        bool, typer.Option("--all", help="List every BLE device, not only limbs.")
    ] = False,
) -> None:
    """List nearby limbs: BLE devices advertising the Nordic UART Service.

    Example: daq scan, then daq run --driver ble --address ADDRESS
    """
    import asyncio

    from daq.drivers.ble import backends
    from daq.drivers.ble import scan as ble_scan

    if not (math.isfinite(timeout) and timeout > 0):
        raise ConfigError(f"--timeout must be a positive number of seconds, got {timeout:g}")
    _, scanner_backend = backends(ble_backend_from_environment() or "platform")
    found = asyncio.run(
        ble_scan(timeout, every_device=every_device, scanner_backend=scanner_backend)
    )
    if not found:
        what = (
            "BLE devices" if every_device else "limbs (devices advertising the Nordic UART Service)"
        )
        print(f"no {what} found in {timeout:g} s", file=sys.stderr)
        return
    print(f"{'address':<20} {'rssi':>5}  {'limb':<4}  name")
    for device in found:
        limb = "yes" if device.limb else "no"
        print(f"{device.address:<20} {device.rssi:>5}  {limb:<4}  {device.name or '-'}")


def emulate(
    plant: Annotated[
        Path | None, typer.Option(help="A plant parameter file (JSON) for the simulated limb.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed for the simulated sensor's noise.")] = 0,
    link: Annotated[
        Path | None,
        typer.Option(help="Also make this path a symlink to the pty, for a stable --port."),
    ] = None,
    protocol_version: Annotated[
        int, typer.Option(help="The link protocol version to claim.", rich_help_panel=FAULTS)
    ] = 1,
    corrupt_rate: Annotated[
        float,
        typer.Option(help="Share of frames sent with one byte damaged.", rich_help_panel=FAULTS),
    ] = 0.0,
    drop_rate: Annotated[
        float, typer.Option(help="Share of frames never sent.", rich_help_panel=FAULTS)
    ] = 0.0,
    latency_ms: Annotated[
        float, typer.Option(help="Delay on every frame sent, ms.", rich_help_panel=FAULTS)
    ] = 0.0,
    garbage_every: Annotated[
        float | None,
        typer.Option(help="Send random bytes every this many seconds.", rich_help_panel=FAULTS),
    ] = None,
    freeze_after: Annotated[
        float | None,
        typer.Option(
            help="Seconds after the host connects when the sensor freezes.", rich_help_panel=FAULTS
        ),
    ] = None,
    sensor_fault_after: Annotated[
        float | None,
        typer.Option(
            help="Seconds after the host connects when the sensor fails.", rich_help_panel=FAULTS
        ),
    ] = None,
    sensor_stop_after: Annotated[
        float | None,
        typer.Option(
            help="Seconds after the host connects when the sensor stops.", rich_help_panel=FAULTS
        ),
    ] = None,
    mute_after: Annotated[
        float | None,
        typer.Option(
            help="Seconds after the host connects when the limb goes mute.",
            rich_help_panel=FAULTS,
        ),
    ] = None,
    legacy_ascii: Annotated[
        bool,
        typer.Option(
            help="Talk like the lab's old firmware (ASCII lines, no frames).",
            rich_help_panel=FAULTS,
        ),
    ] = False,
) -> None:
    """Run an emulated limb on a pseudo-terminal and print its path.

    The simulated limb behind the link protocol (docs/protocol.md), watchdog and all.
    The fault times count from the host's connection (its HELLO), for every trial.

    Example: daq emulate (prints e.g. /dev/pts/4), then in another shell
    daq run --driver serial --port /dev/pts/4. Ctrl-C stops it.
    """
    from daq.emulator.control import paper_controller
    from daq.emulator.firmware import Faults, LimbFirmware
    from daq.emulator.pty import PtyEmulator
    from daq.errors import LinkPathInUseError
    from daq.sim.params import LimbParams

    if seed < 0:
        raise ConfigError(f"--seed must be 0 or more, got {seed}")
    if not 0 <= protocol_version <= 255:
        raise ConfigError(f"--protocol-version is a byte (0 to 255), got {protocol_version}")
    for name, rate in (("--corrupt-rate", corrupt_rate), ("--drop-rate", drop_rate)):
        if not 0.0 <= rate <= 1.0:
            raise ConfigError(f"{name} is a share between 0 and 1, got {rate:g}")
    if not 0.0 <= latency_ms <= MAX_LATENCY_MS:
        raise ConfigError(
            f"--latency-ms must be between 0 and {MAX_LATENCY_MS:g} ms, got {latency_ms:g}"
        )
    if garbage_every is not None and not (math.isfinite(garbage_every) and garbage_every > 0):
        raise ConfigError(
            f"--garbage-every must be a positive number of seconds, got {garbage_every:g}"
        )
    for name, after in (
        ("--freeze-after", freeze_after),
        ("--sensor-fault-after", sensor_fault_after),
        ("--sensor-stop-after", sensor_stop_after),
        ("--mute-after", mute_after),
    ):
        if after is not None and not (math.isfinite(after) and after >= 0):
            raise ConfigError(f"{name} must be a number of seconds, 0 or more, got {after:g}")
    params = LimbParams.load(plant) if plant else LimbParams()
    faults = Faults(
        protocol_version=protocol_version,
        corrupt_rate=corrupt_rate,
        drop_rate=drop_rate,
        latency_s=latency_ms / 1000.0,
        garbage_every_s=garbage_every,
        freeze_after_s=freeze_after,
        sensor_fault_after_s=sensor_fault_after,
        sensor_stop_after_s=sensor_stop_after,
        mute_after_s=mute_after,
        legacy_ascii=legacy_ascii,
        seed=seed,
    )
    firmware = LimbFirmware(params, seed=seed, faults=faults, controller=paper_controller)
    try:
        emulator = PtyEmulator(firmware, link=link)
    except LinkPathInUseError as exc:
        raise ConfigError(
            f"--link {link} is in use: another emulator serves {exc.target} through it; "
            "stop that one or choose another path"
        ) from exc
    except FileExistsError as exc:
        raise ConfigError(f"--link {link} exists and is not a symlink; choose another") from exc
    except OSError as exc:
        raise ConfigError(f"cannot make the pseudo-terminal or --link: {exc}") from exc

    def stop(signum: int, _frame: FrameType | None) -> None:
        emulator.stop_soon()

    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, stop)
    print(emulator.path, flush=True)
    where = f"{emulator.path}" + (f" (also {link})" if link else "")
    print(
        f"emulated limb on {where}: protocol v{protocol_version}, 115200 8N1; "
        f"run: daq run --driver serial --port {link or emulator.path}   (Ctrl-C stops)",
        file=sys.stderr,
        flush=True,
    )
    try:
        emulator.run()
    finally:
        emulator.stop()  # switches PWM off, as the firmware does on every exit path
        applied = firmware.applied
        state = "off" if not applied.any() else f"ON ({applied[0]:+.3f}, {applied[1]:+.3f})"
        how = (
            " (the coils were driven: switched off at exit)"
            if emulator.switched_off_at_exit
            else ""
        )
        print(
            f"emulator stopped: {firmware.stats.line()}; PWM at exit: {state}{how}",
            file=sys.stderr,
            flush=True,
        )
