"""A long real-time trial over the emulated serial link with seeded faults.

python -m benchmarks soak        (one hour at 500 Hz; DAQ_BENCH_SOAK_S=120 for two minutes)

The emulated limb runs in its own process on a pseudo-terminal (as ``daq emulate`` does) and
drops and corrupts a share of the frames it sends, with a seeded generator, and stalls its
transmissions once a minute (a delay spike: the frames are held, then sent together). The
host runs ``svd-hanus`` on a figure eight at 500 Hz in real time, with full recording, and a
subscriber reads its resident memory every minute. Both sides run at real-time priority
(SCHED_FIFO, as the README advises for long real-time trials) where the system allows it,
so that the figures are the harness's and not the neighbours' on a shared machine.
Afterwards the benchmark checks, from the recording and the two sides' counters:

* samples lost: ticks the loop ran that the recording does not hold (0);
* bad frames the host counted against the frames the limb corrupted (equal), and frames the
  host saw missing against those the limb dropped or corrupted;
* resident memory at the first tick and at the end;
* the worst lateness and the skipped ticks;
* each coil's worst mean duty over the thermal window, from the commands as recorded, each
  held until the next but never past the limb's watchdog
  (:func:`daq.analysis.metrics.worst_window_duties`), against the budget.

The figures are printed and written as JSON to ``benchmarks/results/soak-<time>.json``
(``DAQ_BENCH_RESULTS`` names another folder).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import benchmarks
from benchmarks import Result
from benchmarks.bench_memory import MemoryCurve, rss_mb

WRITES_ITS_OWN_RESULT = True
"""Its record (the run's figures and the memory curve) is written by :func:`run`."""

RATE_HZ = 500.0
DROP_RATE = 0.002
CORRUPT_RATE = 0.002
SPIKE_EVERY_S = 60.0
SPIKE_S = 0.2
"""Shorter than the host's link timeout (0.5 s): the trial must ride through it."""
SEED = 7


def _rt_allowed() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (OSError, AttributeError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def _counter(line: str, name: str) -> int:
    found = re.search(rf"\b{name}=(\d+)", line)
    return int(found.group(1)) if found else -1


def _emulator(duration_s: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "benchmarks.bench_soak", "emulate"],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "DAQ_BENCH_SOAK_S": str(duration_s)},
    )


def run() -> list[Result]:
    from daq import load
    from daq.analysis.metrics import worst_window_duties
    from daq.trial.spec import TrialSpec, run_trial

    duration = float(os.environ.get("DAQ_BENCH_SOAK_S", "3600"))
    ran_at = benchmarks.commit()  # now: the checkout may move on during an hour's run
    curve = MemoryCurve(60.0)
    emulator = _emulator(duration)
    assert emulator.stdout is not None
    try:
        port = emulator.stdout.readline().strip()
        spec = TrialSpec(
            controller="svd-hanus",
            reference="figure8",
            rate_hz=RATE_HZ,
            duration_s=duration,
            driver="serial",
            driver_options={"port": port},
            realtime=True,
            rt_priority=_rt_allowed(),
        )
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "soak.mcap"
            result = run_trial(spec, path, subscribers=[curve])
            end_mb = rss_mb()
            frame = load(path)
    finally:
        emulator.send_signal(signal.SIGTERM)
        limb_out, _ = emulator.communicate(timeout=30)
    limb = json.loads(limb_out.strip().splitlines()[-1])
    outcome = result.outcome
    stats = next(e["message"] for e in frame.attrs["events"] if e["kind"] == "link-stats")
    window = spec.safety.thermal_window_s
    worst = worst_window_duties(frame)
    budget = spec.safety.thermal_max_mean_duty
    figures: dict[str, Any] = {
        "duration_s": duration,
        "rate_hz": RATE_HZ,
        "rt_priority": spec.rt_priority,
        "exit_status": outcome.exit_status,
        "reason": outcome.reason,
        "ticks": outcome.ticks,
        "samples_recorded": len(frame),
        "samples_lost": outcome.ticks - len(frame),
        "skipped_ticks": outcome.overruns,
        "worst_lateness_ms": outcome.max_lateness_s * 1e3,
        "lateness_p99_ms": float(np.percentile(frame["lateness_s"], 99) * 1e3),
        "limb_frames_sent": limb["tx_frames"],
        "limb_frames_corrupted": limb["corrupted"],
        "limb_frames_dropped": limb["dropped"],
        "limb_delay_spikes": limb["spikes"],
        "limb_watchdog_trips": limb["watchdog_trips"],
        "host_bad_frames": _counter(stats, "bad_frames"),
        "host_lost_frames": _counter(stats, "lost_frames"),
        "host_rx_frames": _counter(stats, "rx_frames"),
        "rss_first_tick_mb": curve.curve[0][1],
        "rss_end_mb": end_mb,
        "rss_curve_mb": [round(mb, 2) for _, mb in curve.curve],
        "thermal_budget": budget,
        "thermal_window_s": window,
        "worst_window_mean_duty": [round(float(d), 5) for d in worst],
        "link_stats": stats,
    }
    benchmarks.write_result("soak", {"figures": figures}, ran_at=ran_at)
    return [
        Result("trial", outcome.ticks, "ticks", f"{outcome.exit_status}: {outcome.reason}"),
        Result("samples lost (ticks not recorded)", figures["samples_lost"], "samples"),
        Result(
            "bad frames: host counted / limb corrupted",
            figures["host_bad_frames"],
            "frames",
            f"limb corrupted {limb['corrupted']}",
        ),
        Result(
            "frames missing at the host / dropped + corrupted",
            figures["host_lost_frames"],
            "frames",
            f"limb dropped {limb['dropped']} + corrupted {limb['corrupted']}",
        ),
        Result("delay spikes", limb["spikes"], "", f"{SPIKE_S * 1e3:g} ms each"),
        Result("RSS at the first tick", figures["rss_first_tick_mb"], "MB"),
        Result("RSS at the end", end_mb, "MB"),
        Result("worst lateness", figures["worst_lateness_ms"], "ms"),
        Result("lateness p99", figures["lateness_p99_ms"], "ms"),
        Result("skipped ticks", outcome.overruns, "ticks"),
        Result(
            f"worst {window:g} s mean duty, hottest coil",
            float(worst.max()),
            "",
            f"budget {budget:g}",
        ),
    ]


def _emulate() -> None:
    """The limb's process: a pty emulator whose firmware stalls its output once a minute."""
    from daq.emulator.control import paper_controller
    from daq.emulator.faults import Faults
    from daq.emulator.firmware import LimbFirmware
    from daq.emulator.pty import PtyEmulator

    class SpikyFirmware(LimbFirmware):
        """Holds every frame due in a ``SPIKE_S`` stretch once a minute, then sends them."""

        def __init__(self) -> None:
            faults = Faults(drop_rate=DROP_RATE, corrupt_rate=CORRUPT_RATE, seed=SEED)
            super().__init__(seed=SEED, faults=faults, controller=paper_controller)
            self.held: list[bytes] = []
            self.spikes = 0
            self._in_spike = False

        def advance(self, now: float) -> list[bytes]:
            due = super().advance(now)
            phase = now % SPIKE_EVERY_S
            spike = SPIKE_EVERY_S / 2 <= phase < SPIKE_EVERY_S / 2 + SPIKE_S
            if spike and not self._in_spike:
                self.spikes += 1
            self._in_spike = spike
            if spike:
                self.held += due
                return []
            if self.held:
                due, self.held = self.held + due, []
            return due

    if _rt_allowed():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    firmware = SpikyFirmware()
    emulator = PtyEmulator(firmware)
    signal.signal(signal.SIGTERM, lambda signum, frame: emulator.stop_soon())
    print(emulator.path, flush=True)
    try:
        emulator.run()
    finally:
        emulator.stop()
        stats = {**vars(firmware.stats), "spikes": firmware.spikes}
        print(json.dumps(stats), flush=True)


if __name__ == "__main__" and sys.argv[1:] == ["emulate"]:
    _emulate()
