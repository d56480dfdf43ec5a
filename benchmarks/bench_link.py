"""The link: frame encode/decode cost, and round trips to the emulated limb over a real pty
and through bleak with the emulated backend. ``python -m benchmarks link``."""

from __future__ import annotations

import asyncio
import statistics
import time

import serial

from benchmarks import Result
from daq.drivers.ble import BleTransport
from daq.emulator.ble import EmulatedAir, EmulatedPeripheral
from daq.emulator.firmware import LimbFirmware
from daq.emulator.pty import PtyEmulator
from daq.link.framing import FrameDecoder, encode_frame
from daq.link.messages import Heartbeat, HeartbeatReply, Hello, Telemetry

ROUND_TRIPS = 200


def _codec() -> list[Result]:
    message = Telemetry(1_510_000, 337, -104, 5000, -2500, 0x02)
    n = 20_000
    start = time.perf_counter()
    frames = [encode_frame(message, k) for k in range(n)]
    encode_us = (time.perf_counter() - start) / n * 1e6
    stream = b"".join(frames)
    decoder = FrameDecoder("device")
    start = time.perf_counter()
    for offset in range(0, len(stream), 20):  # one BLE notification at a time
        decoder.feed(stream[offset : offset + 20])
    decode_us = (time.perf_counter() - start) / n * 1e6
    assert decoder.stats.frames == n
    return [
        Result("encode TELEMETRY frame", encode_us, "us/frame"),
        Result("decode TELEMETRY frame (20-byte chunks)", decode_us, "us/frame"),
    ]


def _summary(name: str, samples: list[float]) -> list[Result]:
    samples.sort()
    p99 = samples[int(0.99 * (len(samples) - 1))]
    note = f"n={len(samples)}"
    return [
        Result(f"{name} round trip, median", statistics.median(samples) * 1e3, "ms", note),
        Result(f"{name} round trip, p99", p99 * 1e3, "ms", note),
    ]


def heartbeat_round_trips(path: str) -> list[float]:
    """Seconds from each HEARTBEAT written to the port at ``path`` to its reply read back."""
    port = serial.Serial(path, 115200, timeout=1.0)
    try:
        decoder = FrameDecoder("device")
        port.write(encode_frame(Hello(1), 0))
        times = []
        for seq in range(1, ROUND_TRIPS + 1):
            sent = time.perf_counter()
            port.write(encode_frame(Heartbeat(), seq))
            answered = False
            while not answered:
                for frame in decoder.feed(port.read(max(port.in_waiting, 1))):
                    message = frame.message
                    if isinstance(message, HeartbeatReply) and message.acked_seq == seq:
                        answered = True
            times.append(time.perf_counter() - sent)
        return times
    finally:
        port.close()


def _pty() -> list[Result]:
    with PtyEmulator(LimbFirmware()) as limb:
        times = heartbeat_round_trips(limb.path)
    return _summary("pty (emulator thread)", times)


def _ble() -> list[Result]:
    air = EmulatedAir(EmulatedPeripheral())
    client, scanner = air.backends()

    async def main() -> list[float]:
        transport = BleTransport(
            name="daq-limb-emu", client_backend=client, scanner_backend=scanner
        )
        await transport.open()
        decoder = FrameDecoder("device")
        await transport.write(encode_frame(Hello(1), 0))
        times = []
        for seq in range(1, ROUND_TRIPS + 1):
            sent = time.perf_counter()
            await transport.write(encode_frame(Heartbeat(), seq))
            answered = False
            while not answered:
                await asyncio.sleep(0)
                for frame in decoder.feed(transport.receive()):
                    message = frame.message
                    if isinstance(message, HeartbeatReply) and message.acked_seq == seq:
                        answered = True
            times.append(time.perf_counter() - sent)
        await transport.close()
        return times

    return _summary("bleak + emulated backend", asyncio.run(main()))


def run() -> list[Result]:
    return [*_codec(), *_pty(), *_ble()]
