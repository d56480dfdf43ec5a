"""Campaign throughput on the simulated limb: the paper's campaign, whole and per tick.

python -m benchmarks campaign

* ``daq schedule paper-campaign`` with full MCAP recording, as a user runs it (a fresh
  process, so imports count), and the sum of its trials run in one process;
* the reference: python-control's ``input_output_response`` simulating the same closed loop
  (the same simulated limb, the same discrete svd-hanus with Hanus anti-windup and N(u),
  the same references) without recording, for the same trials;
* what a tick costs: the whole trial per tick, and the simulated limb's own share of it
  (``daq/sim``), so a miss says what limits it;
* the per-stage split of one campaign trial (the 60 s K_P 2 trajectory): each stage re-run
  on its own over the trial's own inputs (the simulated limb through its driver on the
  virtual clock with the commands the trial sent, the reference, the controller, the safety
  checks and limits, the recorder), and what is left of the whole trial for the loop and
  its glue (the clock, asyncio, building each sample), in CPU time.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import Result
from daq.campaign.schedule import load_schedule
from daq.core.clock import VirtualClock
from daq.core.safety import SafetyMonitor
from daq.core.samples import Measurement, Outcome
from daq.drivers import make_driver
from daq.recording.memory import MemoryRecording
from daq.recording.writer import McapRecorder
from daq.sim.limb import SimulatedLimb
from daq.trial.spec import TrialSpec, run_trial

REPEATS = 3
"""Each measure is the median of this many runs, the trials and the reference in turn."""


def _command(*options: str) -> float:
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "daq", "schedule", "paper-campaign", "--out", folder, *options],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        return time.perf_counter() - start


def _trials(specs: list[TrialSpec], engine: str = "auto") -> tuple[float, int]:
    ticks = 0
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        for number, spec in enumerate(specs):
            result = run_trial(spec, Path(folder) / f"{number}.mcap", engine=engine)
            ticks += result.outcome.ticks
        return time.perf_counter() - start, ticks


def _limb_only(specs: list[TrialSpec]) -> float:
    """The simulated limb's own work for the campaign's ticks, commands from a fixed law."""
    start = time.perf_counter()
    for spec in specs:
        limb = SimulatedLimb(None, seed=spec.seed)
        limb.reset(0.0)
        period = 1.0 / spec.rate_hz
        u = np.zeros(2)
        for k in range(spec.loop_settings().ticks):
            t = k * period
            limb.advance(t)
            m = limb.latest()
            u = np.array([np.tanh(m.yaw_deg / 90.0), np.tanh(m.pitch_deg / 90.0)]) * 0.5
            limb.advance(t)
            limb.send(t, u)
    return time.perf_counter() - start


def _control_system(spec: TrialSpec, limb: SimulatedLimb) -> Any:
    """One trial's closed loop as a discrete-time python-control system."""
    import control

    ctrl = spec.make_controller()
    reference = spec.make_reference()
    a, b, c, d, h = ctrl.a, ctrl.b, ctrl.c, ctrl.d, ctrl.h  # type: ignore[attr-defined]
    limit = spec.safety.input_limit

    def update(t: float, x: np.ndarray, u: np.ndarray, params: object) -> np.ndarray:
        limb.advance(t)
        m = limb.latest()
        error = reference(t) - np.array([m.yaw_deg, m.pitch_deg])
        unsaturated = c @ x + d @ error
        peak = float(np.max(np.abs(unsaturated)))
        applied = unsaturated if peak <= limit else unsaturated * (limit / peak)
        limb.send(t, applied)
        following = a @ x + b @ error
        if h is not None:
            following = following + h @ (applied - unsaturated)
        return np.asarray(following)

    return control.nlsys(update, None, inputs=0, outputs=2, states=2, dt=1.0 / spec.rate_hz)


def _python_control(specs: list[TrialSpec]) -> float:
    """The same closed loops as discrete-time python-control systems, no recording."""
    import control

    start = time.perf_counter()
    for spec in specs:
        limb = SimulatedLimb(None, seed=spec.seed)
        limb.reset(0.0)
        loop = _control_system(spec, limb)
        period = 1.0 / spec.rate_hz
        n = spec.loop_settings().ticks
        control.input_output_response(loop, np.arange(n) * period, 0, np.zeros(2))
    return time.perf_counter() - start


def _timed(fn: Any) -> float:
    """CPU seconds of ``fn()`` (every thread of the process: the recorder's writer too), so
    that other processes sharing the machine count far less than in a wall time."""
    start = time.process_time()
    fn()
    return time.process_time() - start


def split(spec: TrialSpec, repeats: int = REPEATS) -> dict[str, float]:
    """CPU microseconds per tick of each stage of ``spec``'s trial, best of ``repeats``."""
    import asyncio

    collector = MemoryRecording()
    with tempfile.TemporaryDirectory() as folder:
        run_trial(spec, Path(folder) / "warm.mcap", subscribers=[collector], engine="loop")
        samples = collector.samples
        n = len(samples)
        period = spec.loop_settings().period_s
        times = [s.time_s for s in samples]
        measured = [Measurement(s.sensor_time_s, s.yaw_deg, s.pitch_deg, s.sensor_sequence)
                    for s in samples]  # fmt: skip
        applied = [np.array([s.u1, s.u2]) for s in samples]
        reference = spec.make_reference()
        targets = [reference(t) for t in times]
        vectors = [m.vector() for m in measured]

        def whole() -> None:
            run_trial(spec, Path(folder) / f"{time.perf_counter_ns()}.mcap", engine="loop")

        def limb() -> None:
            clock = VirtualClock()
            driver = make_driver(spec.driver, clock, spec.driver_options, spec.seed)

            async def ticks() -> None:
                await driver.connect()
                for k in range(n):
                    await clock.sleep_until(times[k])
                    await driver.read()
                    await driver.send(applied[k])
                await driver.close()

            asyncio.run(ticks())

        def references() -> None:
            for t in times:
                reference(t)

        def controller() -> None:
            ctrl = spec.make_controller()
            for k in range(n):
                ctrl.compute(targets[k], vectors[k])
                ctrl.update(applied[k])

        def safety() -> None:
            monitor = SafetyMonitor(spec.safety, period)
            for k in range(n):
                monitor.check(measured[k], times[k])
                monitor.limit(applied[k], times[k])

        def recorder() -> None:
            rec = McapRecorder(Path(folder) / f"{time.perf_counter_ns()}.mcap", background=False)
            rec.start({"spec": spec.to_dict()})
            for sample in samples:
                rec.sample(sample)
            rec.stop(Outcome("success", "bench", n, 0, 0.0, times[-1]))

        stages = {
            "whole trial": whole,
            "simulated limb, through its driver": limb,
            "reference": references,
            "controller compute + update": controller,
            "safety check + limit": safety,
            "recorder": recorder,
        }
        best = {
            name: min(_timed(fn) for _ in range(repeats)) / n * 1e6 for name, fn in stages.items()
        }
    parts = sum(value for name, value in best.items() if name != "whole trial")
    best["the loop and its glue (the rest)"] = best["whole trial"] - parts
    return best


def writer_modes(spec: TrialSpec, repeats: int = REPEATS) -> tuple[float, float]:
    """Wall µs per tick of ``spec``'s trial with its chunks written in place (as on simulated
    time) and by the background thread (as in real time), alternated, best of ``repeats``."""
    import asyncio

    from daq.core.loop import TimingLoop

    def once(background: bool, folder: str) -> float:
        clock = VirtualClock()
        driver = make_driver(spec.driver, clock, spec.driver_options, spec.seed)
        recorder = McapRecorder(
            Path(folder) / f"{time.perf_counter_ns()}.mcap", background=background
        )
        loop = TimingLoop(
            driver,
            spec.make_controller(),
            spec.make_reference(),
            clock,
            spec.loop_settings(),
            SafetyMonitor(spec.safety, spec.loop_settings().period_s),
            [recorder],
        )
        start = time.perf_counter()
        outcome = asyncio.run(loop.run({"spec": spec.to_dict()}))
        return (time.perf_counter() - start) / outcome.ticks * 1e6

    in_place, threaded = [], []
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(repeats):
            in_place.append(once(False, folder))
            threaded.append(once(True, folder))
    return min(in_place), min(threaded)


def run() -> list[Result]:
    specs = load_schedule("paper-campaign").trials
    simulated = sum(spec.duration_s for spec in specs)
    # The default (one worker process per CPU) and --jobs 1, alternated.
    commands: list[float] = []
    serial: list[float] = []
    _command()  # not counted: writes the bytecode caches a first run has to
    for _ in range(REPEATS):
        commands.append(_command())
        serial.append(_command("--jobs", "1"))
    command, command_serial = statistics.median(commands), statistics.median(serial)
    # Interleaved, so that both see the same moments of a busy machine.
    runs, references, limbs, loops = [], [], [], []
    _trials(specs)  # not counted: compiles the kernel or loads it from numba's disk cache
    for _ in range(REPEATS):
        runs.append(_trials(specs))
        references.append(_python_control(specs))
        limbs.append(_limb_only(specs))
        loops.append(_trials(specs, "loop"))
    trials = statistics.median(wall for wall, _ in runs)
    on_loop = statistics.median(wall for wall, _ in loops)
    ticks = runs[0][1]
    limb = statistics.median(limbs)
    reference = statistics.median(references)
    ratios = sorted(r / wall for r, (wall, _) in zip(references, runs, strict=True))
    return [
        Result(
            "daq schedule paper-campaign, whole command",
            command,
            "s",
            f"{simulated:g} s simulated, {ticks} ticks, default --jobs; target 1.5",
        ),
        Result("the same with --jobs 1", command_serial, "s", "one process"),
        Result("paper-campaign trials, in one process", trials, "s", "engine auto: the kernel"),
        Result("the same trials, --engine loop", on_loop, "s", "the timing loop"),
        Result("python-control input_output_response, same loops", reference, "s", "reference"),
        Result(
            "ratio: python-control / daq trials",
            statistics.median(ratios),
            "x",
            f"target >= 20; per pair {', '.join(f'{r:.2f}' for r in ratios)}",
        ),
        Result("ratio: loop / kernel trials", on_loop / trials, "x", "same run"),
        Result("per tick, whole trial (recording included)", trials / ticks * 1e6, "us"),
        Result("per tick, the simulated limb alone (daq/sim)", limb / ticks * 1e6, "us"),
        Result("per tick, everything else", (trials - limb) / ticks * 1e6, "us"),
        *(
            Result(f"per tick, 60 s K_P 2 trial, chunks written {how}", value, "us", note)
            for how, value, note in zip(
                ("in place", "by a background thread"),
                writer_modes(specs[3]),
                ("wall; as on simulated time", "as in real time"),
                strict=True,
            )
        ),
    ] + [
        Result(f"split, {name}", value, "us/tick", "" if i else "CPU; 60 s K_P 2, best of 3")
        for i, (name, value) in enumerate(split(specs[3]).items())
    ]
