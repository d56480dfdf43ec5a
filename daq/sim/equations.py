"""The limb's equations, written once: the streaming limb (:mod:`daq.sim.limb`) runs them
in Python, the compiled trial (:mod:`daq.sim.batch`) runs the very same functions through
numba, and the vectorised path (:mod:`daq.sim.model`) builds its arrays from the same
constants (:func:`limb_constants`). The equations themselves are stated in
:mod:`daq.sim.model`'s docstring.

So that one source serves both, the functions here keep to what numba and plain Python
read alike: floats, tuples, a :class:`typing.NamedTuple` of constants, and state in
mutable sequences of floats (Python lists in the streaming limb, where indexing a list is
cheapest; numpy arrays in the kernel). They call only :mod:`math` and each other
(:data:`SHARED`, which the kernel compiles together); the cosine ramp is written out in
the physics step, where a call per coil would cost the streaming limb most.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from daq.sim.faults import STALL_RAMP_S, STALL_VALUE_DEG
from daq.sim.params import LimbParams

YAW_SIGNS = (1.0, -1.0, 1.0, -1.0)
"""Coil u1+, u1−, u2+, u2−: the sign of its pull on yaw (yaw follows u1 + u2)."""
PITCH_SIGNS = (1.0, -1.0, -1.0, 1.0)
"""... and on pitch (pitch follows u1 − u2)."""

MAX_STEP_S = 0.01
"""Longest physics step; steps also end on every command change and sensor sample."""

POSE = ("target yaw", "target pitch", "body yaw", "body pitch", "creep yaw", "creep pitch",
        "yaw", "pitch")  # fmt: skip
"""What the eight numbers of a pose are, in order (degrees)."""


class LimbConstants(NamedTuple):
    """What the physics step reads of :class:`~daq.sim.params.LimbParams`, derived once."""

    share: float
    heat_gain: float
    """t_cool / t_heat: the steady temperature of a lone coil at full duty."""
    cooling_s: float
    a_start: float
    a_width: float
    m_finish: float
    m_width: float
    antagonist_cooling: float
    yaw_pull: tuple[float, float, float, float]
    pitch_pull: tuple[float, float, float, float]
    stiffening: float
    lag_s: float
    creep_gain: float
    creep_s: float


class SensorConstants(NamedTuple):
    """What a sensor reading reads: its rate, noise, filter, deadzone and resolution, and
    the stall fault (``stall_at_s`` infinite when there is none)."""

    rate_hz: float
    noise_deg: float
    filtered: bool
    filter_b: tuple[float, float, float]
    filter_a: tuple[float, float]
    deadzone_deg: float
    resolution_deg: float
    stall_at_s: float
    stall_value: tuple[float, float]


def limb_constants(params: LimbParams, *, babble: bool = False) -> LimbConstants:
    a, tr, b = params.actuators, params.transformation, params.bend
    return LimbConstants(
        share=a.supply_share,
        heat_gain=a.cooling_time_s / a.heating_time_s,
        cooling_s=a.cooling_s(babble=babble),
        a_start=tr.austenite_start,
        a_width=1.0 - tr.austenite_start,
        m_finish=tr.martensite_finish,
        m_width=tr.martensite_start - tr.martensite_finish,
        antagonist_cooling=a.antagonist_cooling,
        yaw_pull=_pulls(b.gain_deg[0], a.strength, YAW_SIGNS),
        pitch_pull=_pulls(b.gain_deg[1], a.strength, PITCH_SIGNS),
        stiffening=b.stiffening,
        lag_s=b.lag_s,
        creep_gain=b.creep_gain,
        creep_s=b.creep_time_s,
    )


def _pulls(
    gain: float, strength: tuple[float, ...], signs: tuple[float, ...]
) -> tuple[float, float, float, float]:
    p = [gain * s * sign for s, sign in zip(strength, signs, strict=True)]
    return (p[0], p[1], p[2], p[3])


def low_pass(
    cutoff_hz: float, rate_hz: float
) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """(b, a) of the sensor's on-board 2nd-order Butterworth low-pass (RBJ biquad)."""
    w0 = 2.0 * math.pi * cutoff_hz / rate_hz
    alpha = math.sin(w0) / math.sqrt(2.0)
    a0 = 1.0 + alpha
    b = ((1 - math.cos(w0)) / 2 / a0, (1 - math.cos(w0)) / a0, (1 - math.cos(w0)) / 2 / a0)
    return b, (-2.0 * math.cos(w0) / a0, (1.0 - alpha) / a0)


def sensor_constants(params: LimbParams, stall_at_s: float | None) -> SensorConstants:
    s = params.sensor
    b, a = low_pass(s.filter_hz, s.rate_hz) if s.filter_hz > 0 else ((0.0, 0.0, 0.0), (0.0, 0.0))
    return SensorConstants(
        rate_hz=s.rate_hz,
        noise_deg=s.noise_deg,
        filtered=s.filter_hz > 0,
        filter_b=b,
        filter_a=a,
        deadzone_deg=s.deadzone_deg,
        resolution_deg=s.resolution_deg,
        stall_at_s=math.inf if stall_at_s is None else stall_at_s,
        stall_value=STALL_VALUE_DEG,
    )


def ramp(x: float) -> float:
    """The Liang–Rogers cosine ramp from 0 (x <= 0) to 1 (x >= 1)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * x)


def lag_factors(tau: float, dt: float) -> tuple[float, float, float]:
    """(a, b_new, b_old) of the exact first-order-hold step x' = a·x + b_new·v' + b_old·v."""
    a = math.exp(-dt / tau)
    ratio = tau / dt * (1.0 - a)
    return a, 1.0 - ratio, ratio - a


def step_factors(c: LimbConstants, dt: float) -> tuple[float, float, float, float, float, float]:
    """What a step of ``dt`` multiplies by: the thermal decay and gain, and the body's and
    the creep's first-order-hold factors (a, b_old; b_new = 1 − a − b_old)."""
    decay = math.exp(-dt / c.cooling_s)
    lag_a, _, lag_old = lag_factors(c.lag_s, dt)
    creep_a, _, creep_old = lag_factors(c.creep_s, dt)
    return decay, (1.0 - decay) * c.heat_gain, lag_a, lag_old, creep_a, creep_old


def physics_step(
    c: LimbConstants,
    temps: Any,
    fracs: Any,
    pose: Any,
    duties: Any,
    heating: Any,
    load: Any,
    dt: float,
    factors: tuple[float, float, float, float, float, float],
) -> None:
    """Advance ``dt`` seconds with the four coil ``duties`` held, in place: ``temps`` and
    ``fracs`` (per coil), ``pose`` (see :data:`POSE`). ``heating`` is 1 per coil, or 0 for
    a coil that has stopped heating (a fault); ``load`` the external (yaw, pitch) moment
    held over the step, in degrees of the unpowered limb's passive deflection
    (:mod:`daq.sim.disturbance`: it adds to the coils' pull); ``factors`` are
    :func:`step_factors`'."""
    decay, gain, lag_a, lag_old, creep_a, creep_old = factors
    lag_new = 1.0 - lag_a - lag_old
    total = duties[0] + duties[1] + duties[2] + duties[3]
    share, faster = c.share, c.antagonist_cooling
    a_start, a_width, m_finish, m_width = c.a_start, c.a_width, c.m_finish, c.m_width
    # The antagonists' fractions at the start of the step (coil i's is i ^ 1's).
    before = (fracs[1], fracs[0], fracs[3], fracs[2])
    pull_yaw = pull_pitch = contracted = 0.0
    for i in range(4):
        d = duties[i]
        power = heating[i] * d / (1.0 + share * (total - d))
        if faster != 0.0:
            # Heat lost faster while the antagonist contracts.
            rate = 1.0 + faster * before[i]
            decay = math.exp(-dt * rate / c.cooling_s)
            gain = (1.0 - decay) * c.heat_gain / rate
        temp = decay * temps[i] + gain * power
        temps[i] = temp
        # The two branches of the hysteresis: the cosine ramp (model.ramp) written out.
        x = (temp - a_start) / a_width
        heat = 0.0 if x <= 0.0 else 1.0 if x >= 1.0 else 0.5 - 0.5 * math.cos(math.pi * x)
        x = (temp - m_finish) / m_width
        cool = 0.0 if x <= 0.0 else 1.0 if x >= 1.0 else 0.5 - 0.5 * math.cos(math.pi * x)
        low, high = (heat, cool) if heat <= cool else (cool, heat)
        frac = fracs[i]
        frac = low if frac < low else high if frac > high else frac
        fracs[i] = frac
        pull_yaw += c.yaw_pull[i] * frac
        pull_pitch += c.pitch_pull[i] * frac
        contracted += frac
    stiffness = 1.0 + c.stiffening * contracted
    # An external moment bends the limb as the pull does (x + 0.0 is x: no load, no change).
    new_yaw, new_pitch = (pull_yaw + load[0]) / stiffness, (pull_pitch + load[1]) / stiffness
    old_yaw, old_pitch = pose[0], pose[1]
    body_yaw = lag_a * pose[2] + lag_new * new_yaw + lag_old * old_yaw
    body_pitch = lag_a * pose[3] + lag_new * new_pitch + lag_old * old_pitch
    pose[0], pose[1], pose[2], pose[3] = new_yaw, new_pitch, body_yaw, body_pitch
    g = c.creep_gain
    if g > 0:
        creep_new = 1.0 - creep_a - creep_old
        creep_yaw = creep_a * pose[4] + g * (creep_new * new_yaw + creep_old * old_yaw)
        creep_pitch = creep_a * pose[5] + g * (creep_new * new_pitch + creep_old * old_pitch)
        pose[4], pose[5] = creep_yaw, creep_pitch
        pose[6], pose[7] = body_yaw + creep_yaw, body_pitch + creep_pitch
    else:
        pose[6], pose[7] = body_yaw, body_pitch


def sensor_reading(
    s: SensorConstants,
    yaw: float,
    pitch: float,
    noise_yaw: float,
    noise_pitch: float,
    filtered: Any,
    reported: Any,
    stall_from: Any,
    t: float,
    start_t: float,
) -> tuple[float, float]:
    """One reading of the true bend (``yaw``, ``pitch``) taken at ``t``, the limb reset at
    ``start_t``: white noise (the two unit normals given, drawn only if there is noise),
    the on-board filter (state ``filtered``, four floats), the deadzone (the values last
    ``reported``, two), the stall fault (``stall_from``: [taken, yaw, pitch], where its ramp
    started) and the quantisation."""
    if s.noise_deg > 0:
        yaw, pitch = yaw + s.noise_deg * noise_yaw, pitch + s.noise_deg * noise_pitch
    if s.filtered:
        b0, b1, b2 = s.filter_b
        a1, a2 = s.filter_a
        out = b0 * yaw + filtered[0]
        filtered[0] = b1 * yaw - a1 * out + filtered[1]
        filtered[1] = b2 * yaw - a2 * out
        yaw = out
        out = b0 * pitch + filtered[2]
        filtered[2] = b1 * pitch - a1 * out + filtered[3]
        filtered[3] = b2 * pitch - a2 * out
        pitch = out
    if s.deadzone_deg > 0:
        if abs(yaw - reported[0]) > s.deadzone_deg:
            reported[0] = yaw
        if abs(pitch - reported[1]) > s.deadzone_deg:
            reported[1] = pitch
        yaw, pitch = reported[0], reported[1]
    if t >= start_t + s.stall_at_s:
        if stall_from[0] == 0.0:
            stall_from[0], stall_from[1], stall_from[2] = 1.0, yaw, pitch
        x = (t - start_t - s.stall_at_s) / STALL_RAMP_S
        # Overshoot of about 10 % near the end of the ramp, then exactly the fault value.
        ramp = 0.0 if x <= 0.0 else 1.0 if x >= 1.0 else 0.5 - 0.5 * math.cos(math.pi * x)
        shape = 1.0 if x >= 1.0 else ramp * (1.0 + 0.4 * math.sin(math.pi * x))
        yaw = stall_from[1] + (s.stall_value[0] - stall_from[1]) * shape
        pitch = stall_from[2] + (s.stall_value[1] - stall_from[2]) * shape
    step = s.resolution_deg
    return round(yaw / step) * step, round(pitch / step) * step


def pair_duties(u1: float, u2: float) -> tuple[float, float, float, float]:
    """Pair commands (u1, u2) as the four coils' duties (u1+, u1−, u2+, u2−)."""
    return (max(u1, 0.0), max(-u1, 0.0), max(u2, 0.0), max(-u2, 0.0))


SHARED = ("ramp", "lag_factors", "step_factors", "physics_step", "sensor_reading", "pair_duties")
"""The functions the compiled trial runs as they are written here."""
