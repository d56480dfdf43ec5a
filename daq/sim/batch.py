"""The fast path: a whole closed-loop trial on the simulated limb in one compiled kernel.

Re-running recorded trials (calibration), campaigns, sweeps: all of them run the timing
loop's arithmetic tick by tick. Here the same arithmetic runs compiled
(:mod:`daq.sim.kernel`): the limb's physics and sensor from :mod:`daq.sim.equations` (the
very functions the streaming limb runs), its link with delays, jitter and faults, a
built-in controller, a built-in reference or command file, and the host's safety checks,
input limit and thermal budget. Tested against the timing loop to 1e-9, tick for tick.

The inputs arrive as records of numbers (:class:`Law`, :class:`ReferenceTable`,
:class:`Checks`), so the simulator still knows nothing of the ``controllers`` package;
:mod:`daq.trial.engine` builds them from a trial's own controller, reference and limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from daq.core.errors import ConfigError
from daq.sim import kernel as k
from daq.sim.equations import MAX_STEP_S, limb_constants, sensor_constants
from daq.sim.faults import Faults
from daq.sim.params import LimbParams

Array = NDArray[np.float64]

SATURATIONS = {"clip": 0, "preserve_direction": 1}
ABORTS = ("", "sensor fault", "angle limit", "sensor stalled", "sensor silent", "command")
"""Why the host stopped a trial, by the kernel's code (``daq.sim.kernel.WHY_*``)."""
REFERENCE_KINDS = {"ticks": 0, "step": 1, "figure8": 2, "circle": 3, "paper": 4, "csv": 5}


class Law(NamedTuple):
    """A built-in controller as numbers: the PI family's discrete u_c = C·v + D·e,
    v' = A·v + B·e (+ H·(u_a − u_c) with ``hanus``), or open loop's u = D·r (D = G⁻¹)."""

    kind: int
    """0: the PI family; 1: open loop."""
    a: Array
    b: Array
    c: Array
    d: Array
    h: Array
    hanus: bool
    identity: bool
    """A and C are exactly the identity (the PI family's): u_c = v + D·e, as the
    controller computes it."""
    saturation: int
    """:data:`SATURATIONS`: the controller's own, before the safety limits."""
    input_limit: float
    fused: bool
    """Matrix times vector rounded as numpy's ``@`` does here (:func:`numpy_matvec_fused`)."""


def numpy_matvec_fused() -> bool:
    """Whether numpy's ``@`` of a 2-column matrix and a vector rounds each row as
    fma(a, x, b·y) (an FMA-using BLAS) rather than a·x + b·y, so that the kernel's
    controller rounds as the Python one does. Probed once, on numbers where the two differ."""
    global _FUSED
    if _FUSED is None:
        from daq.sim.kernel import fma

        rng = np.random.default_rng(0)
        fused = plain = True
        for _ in range(64):
            m, x = rng.standard_normal((2, 2)), rng.standard_normal(2)
            y = (m @ x).tolist()
            fused &= y == [fma(m[i, 0], x[0], m[i, 1] * x[1]) for i in (0, 1)]
            plain &= y == [m[i, 0] * x[0] + m[i, 1] * x[1] for i in (0, 1)]
        _FUSED = fused and not plain
    return _FUSED


_FUSED: bool | None = None


class ReferenceTable(NamedTuple):
    kind: int
    """:data:`REFERENCE_KINDS`."""
    amplitude_deg: float
    period_s: float
    on_s: float
    off_s: float
    hold_s: float
    times: Array
    """A command file's times; the paper's yaw waypoints."""
    values: Array
    """(N, 2) per tick, or a command file's values; the paper's pitch waypoints (column 0)."""


class LinkConstants(NamedTuple):
    command_delay_s: float
    sensor_delay_s: float
    jitter_s: float
    drop_probability: float
    spike_rate_hz: float
    spike_s: float
    dead_coil: int
    max_step_s: float


class Checks(NamedTuple):
    """:class:`daq.core.safety.SafetyLimits` as the monitor applies them on one trial."""

    sensor_range_deg: float
    angle_limit_deg: float
    stall_s: float
    silence_s: float
    input_limit: float
    budget: bool
    window_s: float
    capacity: float
    hold_s: float
    reserve_s: float


@dataclass(frozen=True)
class KernelTrial:
    """Per executed tick, what the timing loop would have recorded, and how it ended."""

    ticks: int
    """Ticks run (all of them, unless the host stopped the trial)."""
    why: int
    """0, or the check that stopped it (:data:`ABORTS`), at tick ``ticks``."""
    values: Array
    """(ticks, 9) floats: ``daq.sim.kernel.O_*`` columns."""
    counts: NDArray[np.int64]
    """(ticks, 3): sensor sequence, saturated, limit flags."""
    detail: Array
    """The safety monitor's check state where the trial stopped, the proposed command if
    that was not finite and the thermal budget's worst, its last command charged up to the
    last tick that started (``daq.sim.kernel.D_*``)."""

    @property
    def aborted(self) -> str:
        return ABORTS[self.why]


def reference_table(
    kind: str, *, amplitude_deg: float = 0.0, period_s: float = 1.0, on_s: float = 0.0,
    off_s: float = 0.0, hold_s: float = 0.0, times: Array | None = None,
    values: Array | None = None,
) -> ReferenceTable:  # fmt: skip
    return ReferenceTable(
        REFERENCE_KINDS[kind],
        float(amplitude_deg),
        float(period_s),
        float(on_s),
        float(off_s),
        float(hold_s),
        np.ascontiguousarray(np.zeros(1) if times is None else times, dtype=float),
        np.ascontiguousarray(np.zeros((1, 2)) if values is None else values, dtype=float),
    )


def link_constants(params: LimbParams, faults: Faults) -> LinkConstants:
    link = params.link
    return LinkConstants(
        link.command_delay_s,
        link.sensor_delay_s,
        link.jitter_s,
        faults.drop_probability,
        faults.delay_spike_rate_hz,
        faults.spike_s,
        -1 if faults.dead_coil is None else faults.dead_coil,
        MAX_STEP_S,
    )


def run_kernel(
    params: LimbParams,
    faults: Faults,
    seed: int,
    law: Law,
    reference: ReferenceTable,
    checks: Checks,
    *,
    rate_hz: float,
    ticks: int,
) -> KernelTrial:
    """``ticks`` ticks at ``rate_hz``, as the timing loop runs them on a virtual clock with
    :class:`~daq.drivers.sim.SimDriver` (whose watchdog never trips at these rates)."""
    if reference.kind == 0 and reference.values.shape != (ticks, 2):
        raise ConfigError("the batch path needs one reference per tick")
    period = 1.0 / rate_hz
    limb, sensor = limb_constants(params), sensor_constants(params, faults.stall_at_s)
    link = link_constants(params, faults)
    # temps, fractions, pose, duties, heating, sensor filter, reported, stall, external load
    # (none: a trial with a disturbance runs on the timing loop)
    state = tuple(np.zeros(n) for n in (4, 4, 8, 4, 4, 4, 2, 3, 2))
    state[4][:] = 1.0  # every coil heats
    ls = np.zeros(9)
    ls[k.L_LAST_COMMAND] = ls[k.L_LAST_ARRIVAL] = -math.inf
    ls[k.L_DEAD_AT] = math.inf if faults.dead_coil is None else 0.0 + faults.dead_coil_at_s
    samples = int(ticks * period * params.sensor.rate_hz) + 16
    spikes = int(8.0 / faults.spike_s) + 64 if faults.delay_spike_rate_hz > 0 else 1
    queues = (np.zeros(ticks + 1), np.zeros((ticks + 1, 4)), np.zeros((samples, 5)),
              np.zeros((spikes, 2)))  # fmt: skip
    # The noise's and the jitter's numbers drawn ahead, in bulk (the same numbers, in the
    # order the ticks take them: two a sensor sample; one a sample and one a command).
    noise_rng, jitter_rng, fault_rng = (np.random.default_rng([seed, p]) for p in (2, 3, 1))
    noisy, jittery = params.sensor.noise_deg > 0, params.link.jitter_s > 0
    rngs = (
        noise_rng.standard_normal(2 * samples) if noisy else np.zeros(0),
        jitter_rng.random(samples + ticks + 1) if jittery else np.zeros(0),
        fault_rng,
    )
    thermal = (np.zeros(11), np.zeros((ticks + 2, 5)), np.zeros(2, dtype=np.int64))
    values, counts = np.zeros((ticks, 9)), np.zeros((ticks, 3), dtype=np.int64)
    detail = np.zeros(k.DETAIL)
    detail[k.D_LAST_SEQUENCE] = -1.0
    done, why = k.compiled()["run_ticks"](
        limb, sensor, link, law, reference, checks, period, int(ticks), state, ls,
        np.zeros(k.COUNTERS, dtype=np.int64), queues, rngs, thermal, values, counts, detail,
    )  # fmt: skip
    return KernelTrial(int(done), int(why), values[:done], counts[:done], detail)


# -- the noiseless closed loop, as calibration re-runs the lab's logs ---------------------
@dataclass(frozen=True)
class LinearLaw:
    """A discrete controller u_c = C·v + D·e, v' = A·v + B·e (+ H·(u_a − u_c) if Hanus)."""

    a: Array
    b: Array
    c: Array
    d: Array
    h: Array | None
    saturation: str
    """``clip`` (each input alone) or ``preserve_direction`` (N(u))."""
    input_limit: float

    def compiled(self) -> Law:
        if self.saturation not in SATURATIONS:
            raise ConfigError(f"unknown saturation {self.saturation!r}")
        identity = bool(np.array_equal(self.a, np.eye(2)) and np.array_equal(self.c, np.eye(2)))
        h = np.zeros((2, 2)) if self.h is None else self.h
        a, b, c, d, h = (
            np.ascontiguousarray(m, dtype=float) for m in (self.a, self.b, self.c, self.d, h)
        )
        return Law(
            0, a, b, c, d, h, self.h is not None, identity, SATURATIONS[self.saturation],
            float(self.input_limit), numpy_matvec_fused(),
        )  # fmt: skip


@dataclass(frozen=True)
class BatchResult:
    """Per executed tick, what the timing loop would have recorded."""

    times: Array
    measured: Array
    """(n, 2) the sensor reading the controller saw."""
    sequence: NDArray[np.int64]
    unsaturated: Array
    applied: Array
    aborted: str
    """Empty if every tick ran, else why the host stopped the trial."""


def run_closed_loop(
    params: LimbParams,
    law: LinearLaw,
    reference: Array,
    *,
    rate_hz: float,
    ticks: int,
    angle_limit_deg: float = 150.0,
    sensor_range_deg: float = 180.0,
    stall_s: float = 2.0,
    silence_s: float = 1.0,
) -> BatchResult:
    """Run ``ticks`` ticks at ``rate_hz`` with the (ticks, 2) ``reference`` at each tick, no
    thermal budget, no faults (the seed is 0: give a noiseless limb for a noiseless run)."""
    reference = np.ascontiguousarray(reference, dtype=float)
    if reference.shape != (ticks, 2):
        raise ConfigError("the batch path needs one reference per tick")
    checks = Checks(sensor_range_deg, angle_limit_deg, stall_s, silence_s, law.input_limit,
                    False, 1.0, 1.0, 1.0, 1.0)  # fmt: skip
    trial = run_kernel(
        params, Faults(), 0, law.compiled(), reference_table("ticks", values=reference), checks,
        rate_hz=rate_hz, ticks=ticks,
    )  # fmt: skip
    v = trial.values
    return BatchResult(
        np.arange(trial.ticks, dtype=float) * (1.0 / rate_hz),
        v[:, [k.O_YAW, k.O_PITCH]],
        trial.counts[:, k.OI_SEQUENCE],
        v[:, [k.O_U1C, k.O_U2C]],
        v[:, [k.O_U1, k.O_U2]],
        trial.aborted,
    )


def compile_ahead() -> None:
    """Compile (or load from the disk cache) the kernel now: a worker's warm-up."""
    law = LinearLaw(np.eye(2), np.eye(2), np.eye(2), np.eye(2), None, "clip", 1.0)
    run_closed_loop(LimbParams(), law, np.zeros((2, 2)), rate_hz=100.0, ticks=2)
