"""The compiled firmware (``firmware/``): HEARTBEAT round trips to ``daq-limb`` over a real
pty, beside the same to the Python emulator, and how long the fuzz driver runs.
``python -m benchmarks firmware`` (builds the firmware in a temporary folder with CMake)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import serial

from benchmarks import Result
from benchmarks.bench_link import ROUND_TRIPS, _summary
from daq.emulator.firmware import LimbFirmware
from daq.emulator.pty import PtyEmulator
from daq.link.framing import FrameDecoder, encode_frame
from daq.link.messages import Heartbeat, HeartbeatReply, Hello

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware"


def _round_trips(path: str) -> list[float]:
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


def run() -> list[Result]:
    if shutil.which("cmake") is None or shutil.which("cc") is None:
        return [Result("firmware benchmarks skipped: no cmake or cc", 0, "")]
    with tempfile.TemporaryDirectory() as folder:
        build = Path(folder)
        for command in (
            ["cmake", "-S", str(FIRMWARE), "-B", str(build), "-DFW_SANITIZE=OFF"],
            ["cmake", "--build", str(build), "--target", "daq-limb", "fw_fuzz"],
        ):
            subprocess.run(command, check=True, capture_output=True)
        limb = subprocess.Popen(
            [str(build / "daq-limb"), "--python", sys.executable],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        try:
            assert limb.stdout is not None
            c_times = _round_trips(limb.stdout.readline().strip())
        finally:
            limb.terminate()
            limb.communicate(timeout=10)
        frames = 1_000_000
        start = time.perf_counter()
        subprocess.run([str(build / "fw_fuzz"), str(frames)], check=True, capture_output=True)
        fuzz_s = time.perf_counter() - start
    with PtyEmulator(LimbFirmware()) as emulator:
        python_times = _round_trips(emulator.path)
    return [
        *_summary("pty, compiled firmware (daq-limb)", c_times),
        *_summary("pty, Python emulator (thread)", python_times),
        Result("fw_fuzz 1M decoder + 200k core frames, no sanitizers", fuzz_s, "s"),
    ]
