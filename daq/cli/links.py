"""``daq scan`` (limbs in BLE range) and ``daq emulate`` (an emulated limb on a pty)."""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Annotated

import typer

from daq.errors import ConfigError

FAULTS = "Faults to inject"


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

    from daq.drivers.ble import backends_from_environment
    from daq.drivers.ble import scan as ble_scan

    if not timeout > 0:
        raise ConfigError(f"--timeout must be positive, got {timeout:g}")
    _, scanner_backend = backends_from_environment()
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
        typer.Option(help="Seconds after start when the sensor freezes.", rich_help_panel=FAULTS),
    ] = None,
    sensor_fault_after: Annotated[
        float | None,
        typer.Option(help="Seconds after start when the sensor fails.", rich_help_panel=FAULTS),
    ] = None,
    sensor_stop_after: Annotated[
        float | None,
        typer.Option(help="Seconds after start when the sensor stops.", rich_help_panel=FAULTS),
    ] = None,
    mute_after: Annotated[
        float | None,
        typer.Option(help="Seconds after start when the limb goes mute.", rich_help_panel=FAULTS),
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

    Example: daq emulate (prints e.g. /dev/pts/4), then in another shell
    daq run --driver serial --port /dev/pts/4. Ctrl-C stops it.
    """
    from daq.emulator.control import paper_controller
    from daq.emulator.firmware import Faults, LimbFirmware
    from daq.emulator.pty import PtyEmulator
    from daq.sim.params import LimbParams

    for name, rate in (("--corrupt-rate", corrupt_rate), ("--drop-rate", drop_rate)):
        if not 0.0 <= rate <= 1.0:
            raise ConfigError(f"{name} is a share between 0 and 1, got {rate:g}")
    if latency_ms < 0:
        raise ConfigError(f"--latency-ms cannot be negative, got {latency_ms:g}")
    if garbage_every is not None and garbage_every <= 0:
        raise ConfigError(f"--garbage-every must be positive, got {garbage_every:g}")
    if not 0 <= protocol_version <= 255:
        raise ConfigError(f"--protocol-version is a byte, got {protocol_version}")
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
    except FileExistsError as exc:
        raise ConfigError(f"--link {link} exists and is not a symlink; choose another") from exc
    except OSError as exc:
        raise ConfigError(f"cannot make the pseudo-terminal or --link: {exc}") from exc

    def stop(signum: int, _frame: FrameType | None) -> None:
        emulator.stop_soon()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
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
        emulator.stop()
        applied = firmware.applied
        state = "off" if not applied.any() else f"ON ({applied[0]:+.3f}, {applied[1]:+.3f})"
        print(
            f"emulator stopped: {firmware.stats.line()}; PWM at exit: {state}",
            file=sys.stderr,
            flush=True,
        )
