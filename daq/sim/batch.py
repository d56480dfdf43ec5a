"""The fast path: a whole closed-loop trial on the simulated limb in one compiled kernel.

Calibrating the limb on closed-loop logs means re-running the recorded trials many times
(the paper's eight are ~455 s of trial time). The timing loop does that tick by tick in
Python; this kernel (numba) does the same arithmetic in the same order — the limb's
event-driven physics (:class:`daq.sim.limb.SimulatedLimb`), its sensor and link delays, a
discrete linear controller with optional Hanus conditioning and its saturation, and the
host's input limit and angle checks — and is tested to give the timing loop's samples to
1e-9 (``tests/test_sim_batch.py``).

What it leaves out, and refuses rather than ignores: sensor noise and link jitter (the
limb draws them from streams of its own, which the kernel does not take yet), faults,
and the thermal budget. The controller arrives as its discrete matrices, so the simulator
still knows nothing of the ``controllers`` package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.core.errors import ConfigError
from daq.sim.limb import MAX_STEP_S, LimbPhysics, _LowPass
from daq.sim.params import LimbParams

Array = NDArray[np.float64]

SATURATIONS = {"clip": 0, "preserve_direction": 1}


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


ABORTS = ("", "sensor fault", "angle limit", "sensor stalled", "sensor silent", "command")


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
    """Run ``ticks`` ticks at ``rate_hz`` with the (ticks, 2) ``reference`` at each tick."""
    if params.sensor.noise_deg != 0 or params.link.jitter_s != 0:
        raise ConfigError(
            "the batch path simulates the limb without sensor noise and link jitter; "
            "set both to 0 (or use the timing loop)"
        )
    if law.saturation not in SATURATIONS:
        raise ConfigError(f"unknown saturation {law.saturation!r}")
    reference = np.ascontiguousarray(reference, dtype=float)
    if reference.shape != (ticks, 2):
        raise ConfigError("the batch path needs one reference per tick")
    physics = LimbPhysics(params)
    s, k = params.sensor, params.link
    lowpass = _LowPass(s.filter_hz, s.rate_hz) if s.filter_hz > 0 else None
    limb = np.array(
        [
            physics._share,
            physics._heat_gain,
            physics._cooling,
            physics._a_start,
            physics._a_width,
            physics._m_finish,
            physics._m_width,
            physics._stiffening,
            physics._lag_s,
            physics._creep_gain,
            physics._creep_s,
            s.rate_hz,
            s.resolution_deg,
            s.deadzone_deg,
            k.command_delay_s,
            k.sensor_delay_s,
            1.0 if lowpass is not None else 0.0,
            physics._antagonist_cooling,
        ]
    )
    coefficients = np.array([physics._yaw, physics._pitch], dtype=float)
    filt = np.array([*lowpass.b, *lowpass.a] if lowpass is not None else [0.0] * 5)
    h = law.h if law.h is not None else np.zeros((2, 2))
    kernel = _kernel()
    measured, sequence, unsat, applied, done, why = kernel(
        limb,
        coefficients,
        filt,
        np.ascontiguousarray(law.a, dtype=float),
        np.ascontiguousarray(law.b, dtype=float),
        np.ascontiguousarray(law.c, dtype=float),
        np.ascontiguousarray(law.d, dtype=float),
        np.ascontiguousarray(h, dtype=float),
        law.h is not None,
        SATURATIONS[law.saturation],
        float(law.input_limit),
        reference,
        float(rate_hz),
        int(ticks),
        np.array([angle_limit_deg, sensor_range_deg, stall_s, silence_s], dtype=float),
        MAX_STEP_S,
    )
    period = 1.0 / rate_hz
    times = np.array([i * period for i in range(int(done))])
    return BatchResult(
        times,
        measured[:done],
        sequence[:done],
        unsat[:done],
        applied[:done],
        ABORTS[int(why)],
    )


_COMPILED: Any = None


def _kernel() -> Any:
    """The numba kernel, compiled on first use (and cached on disk)."""
    global _COMPILED, _ramp_numba, _biquad_numba, _sense_numba
    if _COMPILED is None:
        import numba

        _ramp_numba = numba.njit(cache=True)(_ramp)
        _biquad_numba = numba.njit(cache=True)(_biquad)
        _sense_numba = numba.njit(cache=True)(_sense)
        _COMPILED = numba.njit(cache=True, nogil=True)(_closed_loop)
    return _COMPILED


def _ramp(x: float) -> float:
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * x)


def _closed_loop(
    limb: Any, coef: Any, filt: Any, a: Any, b: Any, c: Any, d: Any, h: Any, hanus: bool,
    saturation: int, input_limit: float, reference: Any, rate_hz: float, ticks: int,
    checks: Any, max_step: float,
) -> Any:  # fmt: skip
    share, heat_gain, cooling = limb[0], limb[1], limb[2]
    a_start, a_width, m_finish, m_width = limb[3], limb[4], limb[5], limb[6]
    stiffening, lag_s, creep_gain, creep_s = limb[7], limb[8], limb[9], limb[10]
    sensor_rate, resolution, deadzone = limb[11], limb[12], limb[13]
    command_delay, sensor_delay, use_filter = limb[14], limb[15], limb[16] > 0.0
    faster = limb[17]
    angle_limit, sensor_range, stall_s, silence_s = checks[0], checks[1], checks[2], checks[3]

    measured = np.zeros((ticks, 2))
    sequence_out = np.zeros(ticks, dtype=np.int64)
    unsat_out = np.zeros((ticks, 2))
    applied_out = np.zeros((ticks, 2))

    # -- limb state (LimbPhysics / SimulatedLimb.reset(0)) --
    temps = np.zeros(4)
    fracs = np.zeros(4)
    before = np.zeros(4)
    target = np.zeros(2)
    body = np.zeros(2)
    creep = np.zeros(2)
    angles = np.zeros(2)
    duties = np.zeros(4)
    fstate = np.zeros((2, 2))
    reported = np.zeros(2)
    t_limb = 0.0
    # pending commands and in-flight samples: plain arrays with a head index
    pend_at = np.zeros(ticks + 1)
    pend_duty = np.zeros((ticks + 1, 4))
    pend_head = 0
    pend_tail = 0
    last_command_t = -np.inf
    fly_at = np.zeros(ticks * 8 + 16)
    fly_val = np.zeros((ticks * 8 + 16, 2))
    fly_seq = np.zeros(ticks * 8 + 16, dtype=np.int64)
    fly_head = 0
    fly_tail = 0
    last_arrival_t = -np.inf
    seq = 0

    # the first sample, taken at reset
    latest = np.zeros(2)
    latest[0], latest[1] = _sense_numba(
        angles, use_filter, filt, fstate, deadzone, reported, resolution
    )
    latest_seq = seq
    seq += 1
    next_sample_t = 0.0 + seq / sensor_rate

    # -- controller and host checks --
    state = np.zeros(2)
    last_sequence = -1
    last_new_t = 0.0
    last_values = np.full(2, np.nan)
    have_values = False
    same_since = -1.0
    have_same = False

    period = 1.0 / rate_hz
    done = 0
    why = 0
    m0 = m1 = e0 = e1 = u0 = u1 = p0 = p1 = 0.0
    for k in range(ticks):
        t = 0.0 + k * period
        # -- driver.read(): advance the limb to t --
        for _pass in range(2):  # read, then send's own advance (a no-op at the same t)
            while t_limb < t:
                next_event = min(t, next_sample_t)
                if pend_head < pend_tail and pend_at[pend_head] < next_event:
                    next_event = pend_at[pend_head]
                dt = min(next_event - t_limb, max_step)
                if dt > 0:
                    # LimbPhysics.step
                    decay = math.exp(-dt / cooling)
                    gain = (1.0 - decay) * heat_gain
                    lag_a = math.exp(-dt / lag_s)
                    ratio = lag_s / dt * (1.0 - lag_a)
                    lag_old = ratio - lag_a
                    lag_new = 1.0 - lag_a - lag_old
                    total = duties[0] + duties[1] + duties[2] + duties[3]
                    pull_yaw = 0.0
                    pull_pitch = 0.0
                    contracted = 0.0
                    if faster != 0.0:
                        for i in range(4):
                            before[i] = fracs[i]
                    for i in range(4):
                        dd = duties[i]
                        power = 1.0 * dd / (1.0 + share * (total - dd))
                        if faster != 0.0:
                            rate = 1.0 + faster * before[i ^ 1]
                            decay = math.exp(-dt * rate / cooling)
                            gain = (1.0 - decay) * heat_gain / rate
                        temp = decay * temps[i] + gain * power
                        temps[i] = temp
                        heating = _ramp_numba((temp - a_start) / a_width)
                        cooling_b = _ramp_numba((temp - m_finish) / m_width)
                        if heating <= cooling_b:
                            low, high = heating, cooling_b
                        else:
                            low, high = cooling_b, heating
                        frac = fracs[i]
                        if frac < low:
                            frac = low
                        elif frac > high:
                            frac = high
                        fracs[i] = frac
                        pull_yaw += coef[0, i] * frac
                        pull_pitch += coef[1, i] * frac
                        contracted += frac
                    stiffness = 1.0 + stiffening * contracted
                    new_yaw = pull_yaw / stiffness
                    new_pitch = pull_pitch / stiffness
                    old_yaw, old_pitch = target[0], target[1]
                    by = lag_a * body[0] + lag_new * new_yaw + lag_old * old_yaw
                    bp = lag_a * body[1] + lag_new * new_pitch + lag_old * old_pitch
                    body[0], body[1] = by, bp
                    target[0], target[1] = new_yaw, new_pitch
                    if creep_gain > 0:
                        creep_a = math.exp(-dt / creep_s)
                        cratio = creep_s / dt * (1.0 - creep_a)
                        creep_old = cratio - creep_a
                        creep_new = 1.0 - creep_a - creep_old
                        cy = creep_a * creep[0] + creep_gain * (
                            creep_new * new_yaw + creep_old * old_yaw
                        )
                        cp = creep_a * creep[1] + creep_gain * (
                            creep_new * new_pitch + creep_old * old_pitch
                        )
                        creep[0], creep[1] = cy, cp
                        angles[0], angles[1] = by + cy, bp + cp
                    else:
                        angles[0], angles[1] = by, bp
                    t_limb += dt
                while pend_head < pend_tail and pend_at[pend_head] <= t_limb:
                    for i in range(4):
                        duties[i] = pend_duty[pend_head, i]
                    pend_head += 1
                if t_limb >= next_sample_t:
                    sample_t = next_sample_t
                    fly_val[fly_tail, 0], fly_val[fly_tail, 1] = _sense_numba(
                        angles, use_filter, filt, fstate, deadzone, reported, resolution
                    )
                    fly_seq[fly_tail] = seq
                    seq += 1
                    next_sample_t = 0.0 + seq / sensor_rate
                    arrival = sample_t + sensor_delay + 0.0
                    arrival = max(arrival, last_arrival_t)
                    last_arrival_t = arrival
                    fly_at[fly_tail] = arrival
                    fly_tail += 1
            while fly_head < fly_tail and fly_at[fly_head] <= t:
                latest[0], latest[1] = fly_val[fly_head, 0], fly_val[fly_head, 1]
                latest_seq = fly_seq[fly_head]
                fly_head += 1
            if _pass == 0:
                # -- safety.check(measurement, t) --
                m0, m1 = latest[0], latest[1]
                finite = math.isfinite(m0) and math.isfinite(m1)
                if not finite or abs(m0) > sensor_range or abs(m1) > sensor_range:
                    why = 1
                elif abs(m0) > angle_limit or abs(m1) > angle_limit:
                    why = 2
                elif latest_seq != last_sequence:
                    last_sequence = latest_seq
                    last_new_t = t
                    if not have_values or m0 != last_values[0] or m1 != last_values[1]:
                        last_values[0], last_values[1] = m0, m1
                        have_values = True
                        same_since = t
                        have_same = True
                    elif have_same and t - same_since >= stall_s:
                        why = 3
                elif t - last_new_t >= silence_s:
                    why = 4
                if why != 0:
                    break
                # -- controller.compute --
                e0 = reference[k, 0] - m0
                e1 = reference[k, 1] - m1
                u0 = c[0, 0] * state[0] + c[0, 1] * state[1] + (d[0, 0] * e0 + d[0, 1] * e1)
                u1 = c[1, 0] * state[0] + c[1, 1] * state[1] + (d[1, 0] * e0 + d[1, 1] * e1)
                if saturation == 1:
                    peak = max(abs(u0), abs(u1))
                    if peak <= input_limit:
                        p0, p1 = u0, u1
                    else:
                        p0, p1 = u0 * (input_limit / peak), u1 * (input_limit / peak)
                else:
                    p0 = min(max(u0, -input_limit), input_limit)
                    p1 = min(max(u1, -input_limit), input_limit)
                # -- safety.limit --
                if not (math.isfinite(p0) and math.isfinite(p1)):
                    why = 5
                    break
                peak = max(abs(p0), abs(p1))
                if peak > input_limit:
                    p0, p1 = p0 * (input_limit / peak), p1 * (input_limit / peak)
        if why != 0:
            break
        # -- driver.send(applied): the command reaches the coils after the link delay --
        c0 = min(max(p0, -1.0), 1.0)
        c1 = min(max(p1, -1.0), 1.0)
        at = max(t + command_delay + 0.0, last_command_t)
        last_command_t = at
        pend_at[pend_tail] = at
        pend_duty[pend_tail, 0] = max(c0, 0.0)
        pend_duty[pend_tail, 1] = max(-c0, 0.0)
        pend_duty[pend_tail, 2] = max(c1, 0.0)
        pend_duty[pend_tail, 3] = max(-c1, 0.0)
        pend_tail += 1  # noqa: SIM113 (a queue's tail, not a loop counter)
        # -- controller.update(applied) --
        s0 = a[0, 0] * state[0] + a[0, 1] * state[1] + (b[0, 0] * e0 + b[0, 1] * e1)
        s1 = a[1, 0] * state[0] + a[1, 1] * state[1] + (b[1, 0] * e0 + b[1, 1] * e1)
        if hanus:
            w0, w1 = p0 - u0, p1 - u1
            s0 += h[0, 0] * w0 + h[0, 1] * w1
            s1 += h[1, 0] * w0 + h[1, 1] * w1
        state[0], state[1] = s0, s1
        measured[k, 0], measured[k, 1] = m0, m1
        sequence_out[k] = latest_seq
        unsat_out[k, 0], unsat_out[k, 1] = u0, u1
        applied_out[k, 0], applied_out[k, 1] = p0, p1
        done = k + 1
    return measured, sequence_out, unsat_out, applied_out, done, why


def _sense(
    angles: Any,
    use_filter: bool,
    filt: Any,
    fstate: Any,
    deadzone: float,
    reported: Any,
    resolution: float,
) -> tuple[float, float]:
    """One sensor reading of the bend: on-board filter, deadzone, quantisation."""
    v0, v1 = angles[0], angles[1]
    if use_filter:
        v0 = _biquad_numba(filt, fstate, 0, v0)
        v1 = _biquad_numba(filt, fstate, 1, v1)
    if deadzone > 0:
        if abs(v0 - reported[0]) > deadzone:
            reported[0] = v0
        if abs(v1 - reported[1]) > deadzone:
            reported[1] = v1
        v0, v1 = reported[0], reported[1]
    return np.rint(v0 / resolution) * resolution, np.rint(v1 / resolution) * resolution


def _biquad(filt: Any, fstate: Any, axis: int, x: float) -> float:
    y = filt[0] * x + fstate[axis, 0]
    fstate[axis, 0] = filt[1] * x - filt[3] * y + fstate[axis, 1]
    fstate[axis, 1] = filt[2] * x - filt[4] * y
    return float(y)


_ramp_numba: Any = _ramp
_biquad_numba: Any = _biquad
_sense_numba: Any = _sense
