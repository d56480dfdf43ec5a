"""Tick lateness in real time, and sense-to-command latency through the serial emulator.

python -m benchmarks timing            (30 s per run; DAQ_BENCH_SECONDS=10 for shorter)

For each rate (100, 500 and 1000 Hz; ``DAQ_BENCH_RATES=100,1000`` to choose), in one run and
one after the other:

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

Why a tick was late: every daq run's clock is traced (:class:`TracingClock`), and each tick
later than ``LATE_US`` is put down to one cause: *woke late* (its sleep overshot the margin,
so it woke after the deadline), *spin cut* (it woke in time, but the spin that followed was
held up: preempted, or a long event-loop turn), or *called late* (the previous tick's work
ran past this deadline). Beside it: how many of those ticks had a garbage collection in
them, the oversleep's p99 and largest, and the tick's own work (from the end of one wait
to the start of the next: driver, controller, safety, recording).
"""

from __future__ import annotations

import asyncio
import gc
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import Result
from daq.core.clock import WallClock
from daq.core.errors import DaqError
from daq.core.loop import TimingLoop
from daq.core.safety import SafetyMonitor
from daq.core.samples import Measurement, Vector
from daq.drivers import make_driver
from daq.recording.reader import load
from daq.recording.writer import McapRecorder
from daq.trial.spec import TrialSpec, run_trial, trial_info

RATES = tuple(float(r) for r in os.environ.get("DAQ_BENCH_RATES", "100,500,1000").split(","))
REFERENCE_MARGIN_S = 2e-3
LATE_US = 100.0
"""Ticks later than this are explained by cause."""


class TracingClock(WallClock):
    """The trial's wall clock, keeping (deadline, called, woke or NaN, margin, returned) per
    wait, and when each garbage collection started."""

    def __init__(self) -> None:
        super().__init__()
        self.trace: list[tuple[float, float, float, float, float]] = []
        self.collections: list[float] = []

    async def sleep_until(self, deadline: float) -> None:
        called = time.monotonic()
        await super().sleep_until(deadline)
        woke = math.nan if self.last_wake is None else self.last_wake
        self.trace.append((deadline, called, woke, self.last_margin, time.monotonic()))

    def _collected(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self.collections.append(time.monotonic())

    def __enter__(self) -> TracingClock:
        gc.callbacks.append(self._collected)
        return self

    def __exit__(self, *exc: object) -> None:
        gc.callbacks.remove(self._collected)


def _causes(name: str, clock: TracingClock) -> list[Result]:
    """Why ticks were late, from the clock's trace (see the module's docstring)."""
    trace = np.array(clock.trace)
    deadline, called, woke, margin, returned = trace.T
    late = (returned - deadline) * 1e6 > LATE_US
    woke_late = late & ~np.isnan(woke) & (woke > deadline)
    called_late = late & np.isnan(woke)
    spin_cut = late & ~woke_late & ~called_late
    previous = np.concatenate(([returned[0]], returned[:-1]))
    collections = np.array(clock.collections)
    with_gc = sum(
        1
        for i in np.flatnonzero(late)
        if np.any((collections >= previous[i]) & (collections <= returned[i]))
    )
    slept = ~np.isnan(woke)
    oversleep = (woke[slept] - (deadline[slept] - margin[slept])) * 1e6
    work = (called[1:] - returned[:-1]) * 1e6
    return [
        Result(
            f"{name}: ticks late > {LATE_US:g} us",
            int(late.sum()),
            "",
            f"woke late {int(woke_late.sum())}, spin cut {int(spin_cut.sum())}, "
            f"called late {int(called_late.sum())}; with a gc pass {with_gc}",
        ),
        Result(
            f"{name}: oversleep p99",
            float(np.percentile(oversleep, 99)) if len(oversleep) else math.nan,
            "us",
            f"max {oversleep.max():.0f}; margin p50 {np.median(margin) * 1e6:.0f} us, "
            f"min {margin.min() * 1e6:.0f}"
            if len(oversleep)
            else "never slept: the margin is a whole period, every tick spun",
        ),
        Result(
            f"{name}: tick work p50",
            float(np.median(work)),
            "us",
            f"p99 {np.percentile(work, 99):.0f}, max {work.max():.0f}",
        ),
    ]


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


def _sim(
    rate: float, duration: float, folder: Path, *, rt_priority: bool = False
) -> tuple[np.ndarray, int, TracingClock]:
    spec = TrialSpec(
        reference="figure8",
        rate_hz=rate,
        duration_s=duration,
        realtime=True,
        rt_priority=rt_priority,
    )
    path = folder / f"sim-{rate:g}{'-rt' if rt_priority else ''}.mcap"
    with TracingClock() as clock:
        result = run_trial(spec, path, clock=clock)
    return load(path)["lateness_s"].to_numpy(), result.outcome.overruns, clock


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


def _serial(
    rate: float, duration: float, folder: Path
) -> tuple[np.ndarray, int, np.ndarray, TracingClock]:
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
        clock = TracingClock()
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
        with clock:
            outcome = asyncio.run(loop.run(info))
        if not outcome.ok:
            raise RuntimeError(f"serial trial ended early: {outcome.reason}")
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
    lateness = load(path)["lateness_s"].to_numpy()
    return lateness, outcome.overruns, np.array(probe.latency), clock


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
            lateness, skipped, clock = _sim(rate, duration, folder)
            name = f"{tag} daq run --realtime, sim"
            results += _stats(name, lateness, skipped, "target p99 200")
            results += _causes(name, clock)
            try:
                lateness, skipped, clock = _sim(rate, duration, folder, rt_priority=True)
            except DaqError as exc:  # SCHED_FIFO not allowed here: say so, go on
                results.append(
                    Result(f"{tag} daq run --realtime --rt-priority, sim", 0, "", str(exc))
                )
            else:
                name = f"{tag} daq run --realtime --rt-priority, sim"
                results += _stats(name, lateness, skipped, "SCHED_FIFO on one CPU")
                results += _causes(name, clock)
            lateness, skipped, latency, clock = _serial(rate, duration, folder)
            name = f"{tag} daq run, serial emulator"
            results += _stats(name, lateness, skipped)
            results += _causes(name, clock)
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
