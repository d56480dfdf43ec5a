"""``daq scan`` (limbs in BLE range) and ``daq emulate`` (an emulated limb on a pty, or
the settings of the emulated BLE link).

``DAQ_BLE_BACKEND`` and ``DAQ_BLE_EMULATED_LINK`` are read here, at the CLI's edge, and
nowhere below it: :func:`ble_driver_options` turns them into the BLE driver's ``backend``
and ``emulated_link`` options.
"""

from __future__ import annotations

import math
import os
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.core.errors import ConfigError

if TYPE_CHECKING:
    from daq.emulator.faults import Faults
    from daq.emulator.linklayer import LinkTiming

FAULTS = "Faults to inject"
BLE_LINK = "The emulated BLE link (with --ble)"
BLE_BACKEND_ENV = "DAQ_BLE_BACKEND"
BLE_LINK_ENV = "DAQ_BLE_EMULATED_LINK"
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


def emulated_link_from_environment(backend: str | None) -> str | None:
    """``DAQ_BLE_EMULATED_LINK`` (checked) for the emulator ``backend``; None when unset."""
    from daq.emulator.linklayer import LinkTiming

    link = os.environ.get(BLE_LINK_ENV, "").strip()
    if not link:
        return None
    if backend != "emulator":
        raise ConfigError(
            f"{BLE_LINK_ENV} sets the emulated link: it needs {BLE_BACKEND_ENV}=emulator"
        )
    LinkTiming.parse(link)
    return link


def ble_driver_options(driver: str | None) -> dict[str, str]:
    """The driver options the environment adds for ``driver`` (only ever for ``ble``)."""
    if driver != "ble":
        return {}
    backend = ble_backend_from_environment()
    link = emulated_link_from_environment(backend)
    options = {"backend": backend} if backend is not None else {}
    return options | ({"emulated_link": link} if link is not None else {})


def scan(
    timeout: Annotated[float, typer.Option(help="Seconds to listen for advertisements.")] = 5.0,
    every_device: Annotated[
        bool, typer.Option("--all", help="List every BLE device, not only limbs.")
    ] = False,
    connect: Annotated[
        bool,
        typer.Option(
            "--connect",
            help="Connect to each limb found for its negotiated ATT MTU and connection "
            "interval (where the platform exposes it).",
        ),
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
    backend = ble_backend_from_environment() or "platform"
    client_backend, scanner_backend = backends(backend, emulated_link_from_environment(backend))
    found = asyncio.run(
        ble_scan(
            timeout,
            every_device=every_device,
            scanner_backend=scanner_backend,
            client_backend=client_backend if connect else None,
            connect=connect,
        )
    )
    if not found:
        what = (
            "BLE devices" if every_device else "limbs (devices advertising the Nordic UART Service)"
        )
        print(f"no {what} found in {timeout:g} s", file=sys.stderr)
        return
    link = f"  {'mtu':>4}  {'interval':>11}" if connect else ""
    print(f"{'address':<20} {'rssi':>5}  {'limb':<4}{link}  name")
    for device in found:
        limb = "yes" if device.limb else "no"
        if connect:
            interval = (
                f"{device.interval_ms:g} ms" if device.interval_ms is not None else "not exposed"
            )
            mtu = str(device.att_mtu) if device.att_mtu is not None else "-"
            link = f"  {mtu:>4}  {interval:>11}"
        print(f"{device.address:<20} {device.rssi:>5}  {limb:<4}{link}  {device.name or '-'}")


def _fault(help: str) -> Any:
    return typer.Option(help=help, rich_help_panel=FAULTS)


def _link_setting(help: str) -> Any:
    return typer.Option(help=help, rich_help_panel=BLE_LINK)


# ``daq emulate``'s options, one alias each, so the command reads as its list of settings.
PlantOption = Annotated[
    Path | None, typer.Option(help="A plant parameter file (JSON) for the simulated limb.")
]
SeedOption = Annotated[int, typer.Option(help="Seed for the simulated sensor's noise.")]
PtyLinkOption = Annotated[
    Path | None,
    typer.Option(help="Also make this path a symlink to the pty, for a stable --port."),
]
ProtocolVersionOption = Annotated[int, _fault("The link protocol version to claim.")]
CorruptRateOption = Annotated[float, _fault("Share of frames sent with one byte damaged.")]
DropRateOption = Annotated[float, _fault("Share of frames never sent.")]
LatencyOption = Annotated[float, _fault("Delay on every frame sent, ms.")]
GarbageOption = Annotated[float | None, _fault("Send random bytes every this many seconds.")]
FreezeAfterOption = Annotated[
    float | None, _fault("Seconds after the host connects when the sensor freezes.")
]
SensorFaultAfterOption = Annotated[
    float | None, _fault("Seconds after the host connects when the sensor fails.")
]
SensorStopAfterOption = Annotated[
    float | None, _fault("Seconds after the host connects when the sensor stops.")
]
MuteAfterOption = Annotated[
    float | None, _fault("Seconds after the host connects when the limb goes mute.")
]
LegacyAsciiOption = Annotated[
    bool, _fault("Talk like the lab's old firmware (ASCII lines, no frames).")
]
BleOption = Annotated[
    bool,
    typer.Option(
        "--ble",
        help="Set up the emulated BLE limb instead: print the environment that gives "
        "daq run --driver ble this link.",
        rich_help_panel=BLE_LINK,
    ),
]
IntervalOption = Annotated[float, _link_setting("Connection interval, ms (7.5 to 4000).")]
PeripheralLatencyOption = Annotated[
    int, _link_setting("Events the limb may sleep through with nothing to send.")
]
SupervisionTimeoutOption = Annotated[
    float, _link_setting("No packet for this long drops the link, ms.")
]
MtuOption = Annotated[
    int, _link_setting("The ATT MTU the host offers (the limb's is 247; the smaller one holds).")
]
DataLengthOption = Annotated[
    int, _link_setting("Link-layer payload octets (27 without data length extension).")
]
PacketsPerEventOption = Annotated[int, _link_setting("Link-layer packets each way per event.")]
LossRateOption = Annotated[
    float, _link_setting("Share of packets lost on the air (resent at the next event).")
]
LINK_DEFAULTS = (15.0, 0, 4000.0, 247, 251, 6, 0.0)
"""The BLE link options' defaults, in the order of :func:`emulate`'s parameters."""
PTY_DEFAULTS = (1, 0.0, 0.0, 0.0, False)
"""The defaults of the pty emulator's protocol version, rates, latency and ASCII mode."""


def emulate(
    plant: PlantOption = None,
    seed: SeedOption = 0,
    link: PtyLinkOption = None,
    protocol_version: ProtocolVersionOption = 1,
    corrupt_rate: CorruptRateOption = 0.0,
    drop_rate: DropRateOption = 0.0,
    latency_ms: LatencyOption = 0.0,
    garbage_every: GarbageOption = None,
    freeze_after: FreezeAfterOption = None,
    sensor_fault_after: SensorFaultAfterOption = None,
    sensor_stop_after: SensorStopAfterOption = None,
    mute_after: MuteAfterOption = None,
    legacy_ascii: LegacyAsciiOption = False,
    ble: BleOption = False,
    interval_ms: IntervalOption = LINK_DEFAULTS[0],
    peripheral_latency: PeripheralLatencyOption = LINK_DEFAULTS[1],
    supervision_timeout_ms: SupervisionTimeoutOption = LINK_DEFAULTS[2],
    mtu: MtuOption = LINK_DEFAULTS[3],
    data_length: DataLengthOption = LINK_DEFAULTS[4],
    packets_per_event: PacketsPerEventOption = LINK_DEFAULTS[5],
    loss_rate: LossRateOption = LINK_DEFAULTS[6],
) -> None:
    """Run an emulated limb on a pseudo-terminal and print its path.

    The simulated limb behind the link protocol (docs/protocol.md), watchdog and all.
    The fault times count from the host's connection (its HELLO), for every trial.

    Example: daq emulate (prints e.g. /dev/pts/4), then in another shell
    daq run --driver serial --port /dev/pts/4. Ctrl-C stops it.

    With --ble: the emulated BLE limb lives in the host's own process (bleak's backend, no
    radio), so this prints the environment for it: eval "$(daq emulate --ble
    --interval-ms 30)", then daq run --driver ble --name daq-limb-emu.
    """
    link_settings = (
        interval_ms,
        peripheral_latency,
        supervision_timeout_ms,
        mtu,
        data_length,
        packets_per_event,
        loss_rate,
    )
    afters = {
        "--freeze-after": freeze_after,
        "--sensor-fault-after": sensor_fault_after,
        "--sensor-stop-after": sensor_stop_after,
        "--mute-after": mute_after,
    }
    if ble:
        pty_options = (plant, link, garbage_every, *afters.values())
        pty_settings = (protocol_version, corrupt_rate, drop_rate, latency_ms, legacy_ascii)
        if any(given is not None for given in pty_options) or pty_settings != PTY_DEFAULTS:
            raise ConfigError(
                "--ble takes the link's settings and --seed only: --plant, --link and the "
                "faults are the pty emulator's"
            )
        _print_ble_environment(_link_timing(link_settings, seed))
        return
    if link_settings != LINK_DEFAULTS:
        raise ConfigError("the BLE link's settings (--interval-ms, …) need --ble")
    if seed < 0:
        raise ConfigError(f"--seed must be 0 or more, got {seed}")
    rates = (corrupt_rate, drop_rate)
    faults = _faults(protocol_version, rates, latency_ms, garbage_every, afters, legacy_ascii, seed)
    _serve_on_pty(plant, seed, link, faults)


def _link_timing(settings: tuple[float, int, float, int, int, int, float], seed: int) -> LinkTiming:
    """The emulated BLE link of ``daq emulate --ble``'s settings (checked by LinkTiming)."""
    from daq.emulator.linklayer import LinkTiming

    interval_ms, latency, timeout_ms, mtu, data_length, packets, loss_rate = settings
    return LinkTiming(
        interval_ms=interval_ms,
        peripheral_latency=latency,
        supervision_timeout_ms=timeout_ms,
        central_mtu=mtu,
        data_length=data_length,
        packets_per_event=packets,
        loss_rate=loss_rate,
        seed=seed,
    )


def _faults(
    protocol_version: int,
    rates: tuple[float, float],
    latency_ms: float,
    garbage_every: float | None,
    afters: dict[str, float | None],
    legacy_ascii: bool,
    seed: int,
) -> Faults:
    """The pty emulator's faults, each option checked under its own name."""
    from daq.emulator.faults import Faults

    if not 0 <= protocol_version <= 255:
        raise ConfigError(f"--protocol-version is a byte (0 to 255), got {protocol_version}")
    for name, rate in zip(("--corrupt-rate", "--drop-rate"), rates, strict=True):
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
    for name, after in afters.items():
        if after is not None and not (math.isfinite(after) and after >= 0):
            raise ConfigError(f"{name} must be a number of seconds, 0 or more, got {after:g}")
    freeze, sensor_fault, sensor_stop, mute = afters.values()
    return Faults(
        protocol_version=protocol_version,
        corrupt_rate=rates[0],
        drop_rate=rates[1],
        latency_s=latency_ms / 1000.0,
        garbage_every_s=garbage_every,
        freeze_after_s=freeze,
        sensor_fault_after_s=sensor_fault,
        sensor_stop_after_s=sensor_stop,
        mute_after_s=mute,
        legacy_ascii=legacy_ascii,
        seed=seed,
    )


def _serve_on_pty(plant: Path | None, seed: int, link: Path | None, faults: Faults) -> None:
    """The emulated limb on a pty (and ``link``) with ``faults``, until a signal stops it."""
    from daq.core.errors import LinkPathInUseError
    from daq.emulator.control import paper_controller
    from daq.emulator.firmware import LimbFirmware
    from daq.emulator.pty import PtyEmulator
    from daq.sim.params import LimbParams

    params = LimbParams.load(plant) if plant else LimbParams()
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
        f"emulated limb on {where}: protocol v{faults.protocol_version}, 115200 8N1; "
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


def _print_ble_environment(timing: LinkTiming) -> None:
    """The environment that gives ``daq run --driver ble`` the emulated limb over ``timing``."""
    import shlex

    from daq.emulator.ble import DEFAULT_NAME, LIMB_MTU

    print(f"export {BLE_BACKEND_ENV}=emulator {BLE_LINK_ENV}={shlex.quote(timing.text())}")
    print(
        f"emulated BLE limb {DEFAULT_NAME!r}: ATT MTU {min(timing.central_mtu, LIMB_MTU)}, "
        f"connection interval {timing.interval_ms:g} ms, {timing.packets_per_event} packets "
        f"per event, loss {timing.loss_rate:g}; it runs inside the host's process: eval the "
        f"line above, then run: daq run --driver ble --name {DEFAULT_NAME}",
        file=sys.stderr,
    )
