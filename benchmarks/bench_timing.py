"""Tick lateness in real time, and sense-to-command latency through the serial emulator.

python -m benchmarks timing            (30 s per run; DAQ_BENCH_SECONDS=10 for shorter)

For each rate (100 and 500 Hz), in one run and one after the other:

* the *reference*: a bare asyncio loop that sleeps until a fixed margin before each deadline
  and busy-spins the rest (no work, no event-loop turns while spinning) — the best this
  machine does;
* ``daq run --realtime`` on the simulated limb (the real trial path, recording included);
* the same trial on the serial driver, talking to ``daq emulate`` (a separate process, as a
  real limb would be) over a pseudo-terminal.

Lateness is a tick's actual start minus its deadline (``lateness_s`` in the recording);
skipped ticks are the loop's overruns. Sense-to-command latency (serial runs) is the time
from the driver's ``read()`` handing the loop the latest telemetry sample to the awaited
``send()`` of the command computed from it having written the frame to the port.

Only the public driver API is used (``make_driver``, the ``daq emulate`` command), so this
survives the drivers' internals moving.
"""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import Result
from daq.clock import WallClock
from daq.drivers import make_driver
from daq.loop import TimingLoop
from daq.recording.reader import load
from daq.recording.writer import McapRecorder
from daq.safety import SafetyMonitor
from daq.samples import Measurement, Vector
from daq.trial import TrialSpec, run_trial, trial_info

RATES = (100.0, 500.0)
REFERENCE_MARGIN_S = 2e-3


def seconds() -> float:
    return float(os.environ.get("DAQ_BENCH_SECONDS", "30"))


def _stats(name: str, lateness: np.ndarray, skipped: int, note: str = "") -> list[Result]:
    us = lateness * 1e6
    return [
        Result(f"{name}: lateness p50", float(np.percentile(us, 50)), "us", note),
        Result(f"{name}: lateness p99", float(np.percentile(us, 99)), "us"),
        Result(f"{name}: lateness max", float(us.max()), "us"),
        Result(f"{name}: skipped ticks", skipped, f"of {len(us) + skipped}"),
    ]


async def _reference(rate: float, duration: float, margin: float) -> tuple[np.ndarray, int]:
    """Sleep to ``margin`` before each deadline, then spin; skip to the latest due tick."""
    period = 1.0 / rate
    n = round(duration * rate)
    lateness = []
    skipped = 0
    t0 = time.monotonic() + 0.01
    k = 0
    while k < n:
        deadline = t0 + k * period
        delay = deadline - margin - time.monotonic()
        await asyncio.sleep(max(delay, 0.0))
        while time.monotonic() < deadline:
            pass
        late = time.monotonic() - deadline
        if late >= period:
            due = min(int((time.monotonic() - t0) / period), n)
            skipped += due - k
            k = due
            continue
        lateness.append(late)
        k += 1
    return np.array(lateness), skipped


def _sim(rate: float, duration: float, folder: Path) -> tuple[np.ndarray, int]:
    spec = TrialSpec(reference="figure8", rate_hz=rate, duration_s=duration, realtime=True)
    path = folder / f"sim-{rate:g}.mcap"
    result = run_trial(spec, path)
    return load(path)["lateness_s"].to_numpy(), result.outcome.overruns


class LatencyProbe:
    """A driver wrapper that times read() → send() on the host's monotonic clock."""

    def __init__(self, driver: Any) -> None:
        self.driver = driver
        self.name = driver.name
        self.latency: list[float] = []
        self._read_at: float | None = None
        if hasattr(driver, "drain_events"):
            self.drain_events = driver.drain_events

    async def connect(self) -> None:
        await self.driver.connect()

    async def read(self) -> Measurement:
        measurement: Measurement = await self.driver.read()
        self._read_at = time.monotonic()
        return measurement

    async def send(self, command: Vector) -> None:
        await self.driver.send(command)
        if self._read_at is not None:
            self.latency.append(time.monotonic() - self._read_at)
            self._read_at = None

    async def close(self) -> None:
        await self.driver.close()

    def describe(self) -> dict[str, Any]:
        return dict(self.driver.describe())


def _serial(rate: float, duration: float, folder: Path) -> tuple[np.ndarray, int, np.ndarray]:
    emulator = subprocess.Popen(
        [sys.executable, "-m", "daq", "emulate"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert emulator.stdout is not None
        port = emulator.stdout.readline().strip()
        spec = TrialSpec(
            reference="figure8",
            rate_hz=rate,
            duration_s=duration,
            driver="serial",
            driver_options={"port": port},
        )
        clock = WallClock()
        probe = LatencyProbe(make_driver("serial", clock, spec.driver_options, spec.seed))
        controller, reference = spec.make_controller(), spec.make_reference()
        path = folder / f"serial-{rate:g}.mcap"
        loop = TimingLoop(
            probe,
            controller,
            reference,
            clock,
            spec.loop_settings(),
            SafetyMonitor(spec.safety, spec.loop_settings().period_s),
            [McapRecorder(path)],
        )
        info = trial_info(spec, controller, reference, probe.describe(), "WallClock")
        outcome = asyncio.run(loop.run(info))
        if not outcome.ok:
            raise RuntimeError(f"serial trial ended early: {outcome.reason}")
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
    return load(path)["lateness_s"].to_numpy(), outcome.overruns, np.array(probe.latency)


def run() -> list[Result]:
    duration = seconds()
    results: list[Result] = []
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        for rate in RATES:
            tag = f"{rate:g} Hz"
            lateness, skipped = asyncio.run(_reference(rate, duration, REFERENCE_MARGIN_S))
            results += _stats(
                f"{tag} reference (sleep, spin last {REFERENCE_MARGIN_S * 1e3:g} ms)",
                lateness,
                skipped,
                f"{duration:g} s",
            )
            lateness, skipped = _sim(rate, duration, folder)
            results += _stats(f"{tag} daq run --realtime, sim", lateness, skipped, "target p99 200")
            lateness, skipped, latency = _serial(rate, duration, folder)
            results += _stats(f"{tag} daq run, serial emulator", lateness, skipped)
            us = latency * 1e6
            results += [
                Result(f"{tag} sense-to-command p50", float(np.percentile(us, 50)), "us"),
                Result(
                    f"{tag} sense-to-command p99",
                    float(np.percentile(us, 99)),
                    "us",
                    "target 2000",
                ),
            ]
    return results
