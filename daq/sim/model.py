"""The limb's physics as equations, shared by the streaming simulator and the fitter.

Per coil i (u1+, u1−, u2+, u2−), with its duty d_i and normalised temperature T_i
(0 ambient, 1 austenite finish):

    p_i   = d_i / (1 + share·Σ_{j≠i} d_j)                 the coils share one power wire
    dT_i  = p_i / t_heat − (1 + β·ξ_ī)·T_i / t_cool       heated by PWM, cooled passively
    ξ_i   = play(ξ_i; A(T_i), M(T_i))                     austenite fraction, with hysteresis
    θ*    = g ∘ (D · (s ∘ ξ)) / (1 + κ·Σ ξ)               antagonistic pull through the beam
    τ θ̇_b = θ* − θ_b                                      the silicone body's lag
    τ_c θ̇_c = c·θ* − θ_c                                  slow creep under sustained pull
    θ     = θ_b + θ_c

t_heat and t_cool run times ``thermal_time_scale``: the constants are the lab's babble
runs', the scale the quicker limb its closed-loop logs show (a lab babble run is simulated
unscaled).

A(T) is the heating branch (martensite → austenite between A_s and 1), M(T) the cooling
branch (back between M_s and M_f); ξ only moves when it leaves the band between them (a
play operator), so a coil cooled to ambient above M_f keeps some austenite — the limb does
not return fully to rest. D holds each coil's bending direction from the geometry: a coil
at (±d_x, ±d_y) bends yaw by the sign of its x and pitch by the sign of its y, so yaw
follows u1 + u2 and pitch u1 − u2 (the lab's logs). Both branches use the cosine ramp of
the Liang–Rogers model. ī is coil i's antagonist (u1+ ↔ u1−, u2+ ↔ u2−): with β
(``antagonist_cooling``) > 0 a coil loses heat faster while its antagonist contracts,
taking the antagonist's fraction one step late (the coils are then simulated step by
step); β = 0, off, in the shipped limb.

Held duties make the thermal step exact; ξ is exact at any instant (the play operator is
rate independent and T is monotone between steps); θ uses a first-order hold on θ*.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.sim.equations import (
    PITCH_SIGNS,
    YAW_SIGNS,
    LimbConstants,
    lag_factors,
    limb_constants,
    pair_duties,
    ramp,
)
from daq.sim.params import LimbParams

Array = NDArray[np.float64]

__all__ = [
    "PITCH_SIGNS",
    "YAW_SIGNS",
    "lag_factors",
    "pair_duties",
    "ramp",
]  # one definition, in daq.sim.equations


def ramp_array(x: Array) -> Array:
    clipped = np.clip(x, 0.0, 1.0)
    out: Array = 0.5 - 0.5 * np.cos(np.pi * clipped)
    return out


def coil_duties(u: Array) -> Array:
    """Pair commands (u1, u2) to the four coils' duties (u1+, u1−, u2+, u2−): shape (..., 2)
    to (..., 4), so one command or a whole series (:func:`pair_duties` for one, in floats)."""
    u = np.asarray(u, dtype=float)
    return np.stack(
        [np.maximum(u[..., 0], 0.0), np.maximum(-u[..., 0], 0.0), np.maximum(u[..., 1], 0.0),
         np.maximum(-u[..., 1], 0.0)],
        axis=-1,
    )  # fmt: skip


def shared_power(duties: Array, share: float) -> Array:
    """Each coil's heating power (in units of a lone coil at full duty)."""
    total = duties.sum(axis=-1, keepdims=True)
    out: Array = duties / (1.0 + share * (total - duties))
    return out


def clamp_scan(low: Array, high: Array, start: float) -> Array:
    """x_k = clamp(x_{k−1}, low_k, high_k) along axis 0, by a parallel prefix scan.

    Clamps compose into clamps, so the running composition takes log2(N) vector passes
    instead of a Python loop over samples.
    """
    lo, hi = low.copy(), high.copy()
    n, shift = len(lo), 1
    while shift < n:
        prev_lo, prev_hi = lo[:-shift], hi[:-shift]
        cur_lo, cur_hi = lo[shift:], hi[shift:]
        new_lo = np.minimum(np.maximum(prev_lo, cur_lo), cur_hi)
        new_hi = np.minimum(np.maximum(prev_hi, cur_lo), cur_hi)
        lo = np.concatenate([lo[:shift], new_lo])
        hi = np.concatenate([hi[:shift], new_hi])
        shift *= 2
    out: Array = np.minimum(np.maximum(start, lo), hi)
    return out


def held_average(times: Array, values: Array, edges: Array) -> Array:
    """Mean over each [edges[k], edges[k+1]) of values held from times[i]; 0 before the first."""
    steps = np.diff(times)
    integral = np.concatenate(
        [np.zeros((1, values.shape[1])), np.cumsum(values[:-1] * steps[:, None], 0)]
    )
    index = np.searchsorted(times, edges, side="right") - 1
    safe = np.maximum(index, 0)
    at_edges = integral[safe] + values[safe] * (edges - times[safe])[:, None]
    at_edges[index < 0] = 0.0
    out: Array = np.diff(at_edges, axis=0) / np.diff(edges)[:, None]
    return out


def simulate(
    params: LimbParams,
    command_times: Array,
    commands: Array,
    output_times: Array,
    *,
    dt: float = 0.02,
    babble: bool = False,
) -> Array:
    """True (yaw, pitch) the host would see at ``output_times`` (no noise, no quantisation),
    for pair commands held from ``command_times``, starting at rest at time 0; ``babble``
    for one of the lab's babble runs, whose limb heated and cooled at the unscaled time
    constants (``actuators.thermal_time_scale``).

    Both link delays shift the commands: a reading at host time t shows the limb at
    t − sensor delay, driven by commands sent before that − command delay.
    """
    b = params.bend
    c = limb_constants(params, babble=babble)
    delay = params.link.command_delay_s + params.link.sensor_delay_s
    end = float(max(output_times.max(), 0.0)) + dt
    grid = np.arange(0.0, end + dt, dt)
    edges = np.concatenate([grid, [grid[-1] + dt]])
    power = shared_power(coil_duties(commands), c.share)
    mean_power = held_average(command_times + delay, power, edges)[: len(grid)]
    if c.antagonist_cooling:
        fraction = coupled_fractions(c, mean_power, dt)
    else:
        # Exact thermal step for each interval's mean power: T_k+1 = e·T_k + (1 − e)·T∞.
        decay = math.exp(-dt / c.cooling_s)
        gain = (1.0 - decay) * c.heat_gain
        temps = np.empty_like(mean_power)
        from scipy.signal import lfilter  # local: keeps `import daq` light

        temps[0] = 0.0
        temps[1:] = lfilter([gain], [1.0, -decay], mean_power[:-1], axis=0)
        heating = ramp_array((temps - c.a_start) / c.a_width)
        cooling = ramp_array((temps - c.m_finish) / c.m_width)
        fraction = clamp_scan(np.minimum(heating, cooling), np.maximum(heating, cooling), 0.0)
    target = bend_targets(params, fraction, c)
    angles = first_order_hold_lag(target, b.lag_s, dt)
    if b.creep_gain > 0:
        angles = angles + first_order_hold_lag(b.creep_gain * target, b.creep_time_s, dt)
    out: Array = np.stack([np.interp(output_times, grid, angles[:, j]) for j in (0, 1)], axis=1)
    return out


def coupled_fractions(c: LimbConstants, mean_power: Array, dt: float) -> Array:
    """The austenite fractions on the grid, for (N, 4) mean powers, when each coil loses
    heat ``1 + antagonist_cooling`` x its antagonist's fraction (one step earlier) times as
    fast. The coils no longer evolve apart, so the thermal step and the play operator run
    step by step (compiled)."""
    out: Array = _coupled_kernel()(
        np.ascontiguousarray(mean_power, dtype=float),
        float(dt),
        float(c.cooling_s),
        float(c.heat_gain),
        float(c.a_start),
        float(c.a_width),
        float(c.m_finish),
        float(c.m_width),
        float(c.antagonist_cooling),
    )
    return out


def _coupled_play(
    mean_power: Array,
    dt: float,
    cooling_s: float,
    heat_gain: float,
    a_start: float,
    a_width: float,
    m_finish: float,
    m_width: float,
    faster: float,
) -> Array:
    n = mean_power.shape[0]
    out = np.zeros((n, 4))
    temps = np.zeros(4)
    before = np.zeros(4)
    now = np.zeros(4)
    for k in range(n):
        for i in range(4):
            if k > 0:
                rate = 1.0 + faster * before[i ^ 1]
                decay = math.exp(-dt * rate / cooling_s)
                temps[i] = (
                    decay * temps[i] + (1.0 - decay) * heat_gain / rate * mean_power[k - 1, i]
                )
            x = (temps[i] - a_start) / a_width
            heating = 0.0 if x <= 0.0 else 1.0 if x >= 1.0 else 0.5 - 0.5 * math.cos(math.pi * x)
            x = (temps[i] - m_finish) / m_width
            cooling = 0.0 if x <= 0.0 else 1.0 if x >= 1.0 else 0.5 - 0.5 * math.cos(math.pi * x)
            low, high = (heating, cooling) if heating <= cooling else (cooling, heating)
            frac = before[i]
            now[i] = low if frac < low else high if frac > high else frac
        for i in range(4):
            before[i] = now[i]
            out[k, i] = now[i]
    return out


_COUPLED_KERNEL: Any = None


def _coupled_kernel() -> Any:
    """:func:`_coupled_play`, compiled by numba on first use (and cached on disk)."""
    global _COUPLED_KERNEL
    if _COUPLED_KERNEL is None:
        import numba

        _COUPLED_KERNEL = numba.njit(cache=True)(_coupled_play)
    return _COUPLED_KERNEL


def bend_targets(
    params: LimbParams, fraction: Array, constants: LimbConstants | None = None
) -> Array:
    """θ* for (N, 4) austenite fractions: each coil's pull (its gain, strength and bending
    direction, :class:`~daq.sim.equations.LimbConstants`) through the stiffening beam."""
    c = constants or limb_constants(params)
    stiffness = 1.0 + c.stiffening * fraction.sum(axis=1)
    yaw = (fraction @ np.asarray(c.yaw_pull)) / stiffness
    pitch = (fraction @ np.asarray(c.pitch_pull)) / stiffness
    out: Array = np.stack([yaw, pitch], axis=1)
    return out


def first_order_hold_lag(target: Array, tau: float, dt: float) -> Array:
    from scipy.signal import lfilter

    a, b_new, b_old = lag_factors(tau, dt)
    out: Array = lfilter([b_new, b_old], [1.0, -a], target, axis=0)
    return out


def identified_gain_matrix(
    params: LimbParams, *, duty: float = 0.2, hold_s: float = 20.0
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The limb's gain matrix in degrees per unit duty, rows (yaw, pitch), columns (u1, u2):
    the bend after ``hold_s`` of ±``duty`` on one pair, differenced over the two signs.

    This is what a static controller model can know of the simulated limb; the duty is
    small enough to stay out of the saturating range of the transformation.
    """
    times = np.array([0.0])
    end = np.array([hold_s])
    columns = []
    for pair in (0, 1):
        swing = []
        for sign in (1.0, -1.0):
            command = np.zeros((1, 2))
            command[0, pair] = sign * duty
            swing.append(simulate(params, times, command, end)[0])
        columns.append((swing[0] - swing[1]) / (2.0 * duty))
    g = np.array(columns).T
    return ((float(g[0, 0]), float(g[0, 1])), (float(g[1, 0]), float(g[1, 1])))


def calibrated_matrix(
    plant: str | Path | None = None,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The lab's controller model as fitted: ``lab_loop.model_scale`` x the limb's identified
    gain, in deg per unit duty (rows yaw, pitch), for the plant file given or the shipped one.
    What ``plant_units = "calibrated"`` (the simulated limb's default) inverts."""
    return _calibrated_matrix(str(plant) if plant else None)


def computed_calibrated_matrix(
    params: LimbParams,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """What :func:`calibrated_matrix` stands for, simulated for ``params``."""
    g = np.array(identified_gain_matrix(params)) * params.lab_loop.model_scale
    return (
        (round(float(g[0, 0]), 6), round(float(g[0, 1]), 6)),
        (round(float(g[1, 0]), 6), round(float(g[1, 1]), 6)),
    )


SHIPPED_CALIBRATED_MATRIX = ((36.303687, 31.183891), (34.177963, -29.357951))
"""``calibrated_matrix()`` of the shipped limb, written down so that resolving a default
spec (every ``daq run``) needs no simulation and no scipy import; a test recomputes it."""


@functools.lru_cache(maxsize=64)
def _calibrated_matrix(plant: str | None) -> tuple[tuple[float, float], tuple[float, float]]:
    # Cached: every default spec resolves it, and a sweep builds thousands of specs.
    if plant is None:
        return SHIPPED_CALIBRATED_MATRIX
    return computed_calibrated_matrix(LimbParams.load(plant))
