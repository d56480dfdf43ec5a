""":func:`daq.sim.model.simulate` for the fits, in two stages, the first kept between calls.

A least-squares fit probes one parameter at a time (its finite-difference Jacobian), and
half of the limb's free parameters (the coil strengths, the bend gains, the stiffening,
the body's lag, the creep) act only after the coils' austenite fractions: the slow part of
a simulation (the held commands' mean power, the thermal step, the hysteresis). So each
run's fractions are kept for the thermal constants they were computed with and reused
whenever only the bend changes. The arithmetic is :func:`~daq.sim.model.simulate`'s, step
for step, so the results are bit-identical (``tests/unit/test_model_fit.py`` checks it).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Any

import numpy as np

from daq.model.runs import Array, Run
from daq.sim import model
from daq.sim.equations import LimbConstants, limb_constants
from daq.sim.params import LimbParams

KEPT = 64
"""Fractions kept (runs x thermal constants): a Jacobian's probes of one point, for
every run of a fit."""

_FRACTIONS: OrderedDict[tuple[Any, ...], tuple[Run, Array, Array]] = OrderedDict()


def simulate(params: LimbParams, run: Run, dt: float) -> Array:
    """``model.simulate(params, run's commands, run's output times, dt=dt, babble=run's)``."""
    b = params.bend
    c = limb_constants(params, babble=run.lab_babble)
    delay = params.link.command_delay_s + params.link.sensor_delay_s
    grid, fraction = fractions(run, c, delay, dt)
    target = model.bend_targets(params, fraction, c)
    angles = model.first_order_hold_lag(target, b.lag_s, dt)
    if b.creep_gain > 0:
        angles = angles + model.first_order_hold_lag(b.creep_gain * target, b.creep_time_s, dt)
    out: Array = np.stack([np.interp(run.output_times, grid, angles[:, j]) for j in (0, 1)], axis=1)
    return out


def fractions(run: Run, c: LimbConstants, delay: float, dt: float) -> tuple[Array, Array]:
    """The time grid and the coils' austenite fractions on it (kept, see the module)."""
    # The run itself is kept with its fractions: its id is not reused while it is here.
    key = (id(run), dt, delay, *c[:8])
    found = _FRACTIONS.get(key)
    if found is not None and found[0] is run:
        _FRACTIONS.move_to_end(key)
        return found[1], found[2]
    grid, fraction = _fractions(run, c, delay, dt)
    _FRACTIONS[key] = (run, grid, fraction)
    while len(_FRACTIONS) > KEPT:
        _FRACTIONS.popitem(last=False)
    return grid, fraction


def _fractions(run: Run, c: LimbConstants, delay: float, dt: float) -> tuple[Array, Array]:
    end = float(max(run.output_times.max(), 0.0)) + dt
    grid = np.arange(0.0, end + dt, dt)
    edges = np.concatenate([grid, [grid[-1] + dt]])
    power = model.shared_power(model.coil_duties(run.commands), c.share)
    mean_power = model.held_average(run.command_times + delay, power, edges)[: len(grid)]
    if c.antagonist_cooling:
        return grid, model.coupled_fractions(c, mean_power, dt)
    # Exact thermal step for each interval's mean power: T_k+1 = e·T_k + (1 − e)·T∞.
    decay = math.exp(-dt / c.cooling_s)
    gain = (1.0 - decay) * c.heat_gain
    temps = np.empty_like(mean_power)
    from scipy.signal import lfilter

    temps[0] = 0.0
    temps[1:] = lfilter([gain], [1.0, -decay], mean_power[:-1], axis=0)
    heating = model.ramp_array((temps - c.a_start) / c.a_width)
    cooling = model.ramp_array((temps - c.m_finish) / c.m_width)
    low, high = np.minimum(heating, cooling), np.maximum(heating, cooling)
    return grid, model.clamp_scan(low, high, 0.0)
