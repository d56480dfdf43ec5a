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

from benchmarks import Result
from benchmarks.bench_link import _summary, heartbeat_round_trips
from daq.emulator.firmware import LimbFirmware
from daq.emulator.pty import PtyEmulator

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware"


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
            c_times = heartbeat_round_trips(limb.stdout.readline().strip())
        finally:
            limb.terminate()
            limb.communicate(timeout=10)
        frames = 1_000_000
        start = time.perf_counter()
        subprocess.run([str(build / "fw_fuzz"), str(frames)], check=True, capture_output=True)
        fuzz_s = time.perf_counter() - start
    with PtyEmulator(LimbFirmware()) as emulator:
        python_times = heartbeat_round_trips(emulator.path)
    return [
        *_summary("pty, compiled firmware (daq-limb)", c_times),
        *_summary("pty, Python emulator (thread)", python_times),
        Result("fw_fuzz 1M decoder + 200k core frames, no sanitizers", fuzz_s, "s"),
    ]
