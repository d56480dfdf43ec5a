"""``daq run --realtime`` as a process, ended by a signal."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest

import daq
from tests.support import PYTHON, default_sigint


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_ends_the_trial_safely_with_an_intact_recording(
    tmp_path: Path, sig: signal.Signals
) -> None:
    out = tmp_path / "sig.mcap"
    proc = subprocess.Popen(
        [PYTHON, "-m", "daq", "run", "--realtime", "-d", "30", "--quiet", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    deadline = time.monotonic() + 30
    while not (out.exists() and out.stat().st_size > 0):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(1.0)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == (130 if sig == signal.SIGINT else 143), err
    assert "Traceback" not in err
    frame = daq.load(out)
    assert frame.attrs["complete"] is True
    outcome = frame.attrs["outcome"]
    assert outcome["exit_status"] == "abort" and "interrupted" in outcome["reason"]
    kinds = [e["kind"] for e in frame.attrs["events"]]
    assert "actuators" in kinds  # the final zero command went out
    assert 0 < len(frame) < 3000
