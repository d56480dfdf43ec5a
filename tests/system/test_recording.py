"""A real-time trial killed outright: what its recording keeps."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np

import daq
from tests.support import PYTHON


def test_a_crashed_trial_keeps_all_but_the_last_second(tmp_path: Path) -> None:
    path = tmp_path / "crash.mcap"
    proc = subprocess.Popen(
        [
            PYTHON,
            "-m",
            "daq",
            "run",
            "--realtime",
            "--duration",
            "30",
            "--quiet",
            "--out",
            str(path),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 30
        while not (path.exists() and path.stat().st_size > 0):
            assert time.monotonic() < deadline, "the trial never started"
            time.sleep(0.05)
        started = time.monotonic()
        time.sleep(2.5)
        os.kill(proc.pid, signal.SIGKILL)
        killed_after = time.monotonic() - started
    finally:
        proc.wait()
    frame = daq.load(path)
    assert frame.attrs["complete"] is False
    assert frame.attrs["outcome"] is None
    assert frame["time_s"].iloc[-1] >= killed_after - 1.6
    # Wall-clock ticks may be skipped on a busy machine, but never repeated or reordered.
    assert np.all(np.diff(frame["tick"].to_numpy()) >= 1)
