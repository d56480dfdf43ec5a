"""``daq report`` over 100 one-minute recordings.

python -m benchmarks report

One real 60 s simulated trial, copied 100 times (each copy is a complete recording, read
and summarised on its own). The whole command in a fresh process, the same work in this
process, and the reference in the same run: reading the same files with mcap's own reader
(``iter_messages``) and nothing else.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import Result
from daq.analysis.report import report_frame
from daq.recording.schema import SAMPLE_TOPIC
from daq.trial.spec import TrialSpec, run_trial

RECORDINGS = 100


def run() -> list[Result]:
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name) / "runs"
        folder.mkdir()
        first = folder / "r000.mcap"
        run_trial(TrialSpec(duration_s=60.0), first)
        for k in range(1, RECORDINGS):
            shutil.copy(first, folder / f"r{k:03d}.mcap")
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "daq", "report", str(folder)],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        command = time.perf_counter() - start
        start = time.perf_counter()
        frame = report_frame([folder])
        in_process = time.perf_counter() - start
        assert len(frame) == RECORDINGS
        from mcap.reader import make_reader

        start = time.perf_counter()
        for path in sorted(folder.glob("*.mcap")):
            with open(path, "rb") as stream:
                for _ in make_reader(stream).iter_messages(topics=[SAMPLE_TOPIC]):
                    pass
        library = time.perf_counter() - start
    return [
        Result(f"daq report, {RECORDINGS} one-minute recordings", command, "s", "target 2"),
        Result("  the same, in one process (imports done)", in_process, "s"),
        Result("  mcap's reader over the same files (reference)", library, "s", "read only"),
    ]
