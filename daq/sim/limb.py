"""A simulated SMA limb: coil heating and cooling, a hysteretic transformation, antagonistic
bending, a quantised noisy sensor with an optional on-board filter, and a delaying,
jittering link — plus faults on request (:mod:`daq.sim.faults`).

The equations are in :mod:`daq.sim.model`. Time is whatever the caller says it is: the
limb advances its physics to the time it is given, so it runs as fast as a virtual clock
allows or in step with a wall clock. Inner loops use plain floats and precomputed factors.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from daq.core.samples import Measurement, Vector
from daq.sim.faults import STALL_RAMP_S, STALL_VALUE_DEG, Faults
from daq.sim.model import PITCH_SIGNS, YAW_SIGNS, lag_factors, pair_duties, ramp
from daq.sim.params import LimbParams

MAX_STEP_S = 0.01
"""Longest physics step; steps also end on every command change and sensor sample."""

DRAW_BLOCK = 512
"""Random numbers are drawn this many at a time (a draw of one costs as much as hundreds)."""


class _Draws:
    """One purpose's random numbers from its own seeded stream, drawn a block at a time.

    Each purpose (sensor noise, link jitter) has a stream of its own, so the values one
    gets never depend on how many the other took: a sweep over the link's jitter sees the
    same sensor noise in every trial. A block holds exactly the values single draws would
    have given, in order.
    """

    __slots__ = ("_block", "_draw", "_next")

    def __init__(self, seed: int, purpose: int, kind: Literal["normal", "uniform"]) -> None:
        rng = np.random.default_rng([seed, purpose])
        self._draw = rng.standard_normal if kind == "normal" else rng.random
        self._block: list[float] = []
        self._next = 0

    def take(self) -> float:
        if self._next == len(self._block):
            self._block = self._draw(DRAW_BLOCK).tolist()
            self._next = 0
        value = self._block[self._next]
        self._next += 1
        return value


@dataclass
class LimbState:
    temperature: list[float] = field(default_factory=lambda: [0.0] * 4)
    """Per coil (u1+, u1−, u2+, u2−), normalised: 0 ambient, 1 austenite finish."""
    fraction: list[float] = field(default_factory=lambda: [0.0] * 4)
    """Per coil, the austenite fraction: 0 relaxed martensite, 1 fully contracted."""
    target: list[float] = field(default_factory=lambda: [0.0, 0.0])
    """The bend the coils pull towards, (yaw, pitch) degrees."""
    body: list[float] = field(default_factory=lambda: [0.0, 0.0])
    """The silicone body's lagged bend, (yaw, pitch) degrees."""
    creep: list[float] = field(default_factory=lambda: [0.0, 0.0])
    """The slow creep on top of it, (yaw, pitch) degrees."""
    angles: list[float] = field(default_factory=lambda: [0.0, 0.0])
    """The true bend, body plus creep, (yaw, pitch) degrees."""

    @property
    def angles_deg(self) -> Vector:
        return np.array(self.angles)

    @property
    def activation(self) -> Vector:
        """The austenite fractions as an array."""
        return np.array(self.fraction)


class LimbPhysics:
    """The limb's mechanics with a held input; no sensor, no link."""

    def __init__(self, params: LimbParams) -> None:
        self.params = params
        a, tr, b = params.actuators, params.transformation, params.bend
        self._share = a.supply_share
        self._heat_gain = a.cooling_time_s / a.heating_time_s
        self._cooling = a.cooling_s()
        self._a_start = tr.austenite_start
        self._a_width = 1.0 - tr.austenite_start
        self._m_finish = tr.martensite_finish
        self._m_width = tr.martensite_start - tr.martensite_finish
        self._antagonist_cooling = a.antagonist_cooling
        self._yaw = [b.gain_deg[0] * s * y for s, y in zip(a.strength, YAW_SIGNS, strict=True)]
        self._pitch = [b.gain_deg[1] * s * p for s, p in zip(a.strength, PITCH_SIGNS, strict=True)]
        self._stiffening = b.stiffening
        self._lag_s = b.lag_s
        self._creep_gain = b.creep_gain
        self._creep_s = b.creep_time_s
        self.heating = [1.0, 1.0, 1.0, 1.0]
        """Per coil 1, or 0 for a coil that has stopped heating (a fault)."""
        self.state = LimbState()
        self._factors: dict[float, tuple[float, float, float, float, float, float]] = {}

    def reset(self) -> None:
        self.state = LimbState()
        self.heating = [1.0, 1.0, 1.0, 1.0]

    def _step_factors(self, dt: float) -> tuple[float, float, float, float, float, float]:
        cached = self._factors.get(dt)
        if cached is None:
            decay = math.exp(-dt / self._cooling)
            lag_a, _, lag_old = lag_factors(self._lag_s, dt)
            creep_a, _, creep_old = lag_factors(self._creep_s, dt)
            cached = (decay, (1.0 - decay) * self._heat_gain, lag_a, lag_old, creep_a, creep_old)
            if len(self._factors) < 64:
                self._factors[dt] = cached
        return cached

    def step(self, duties: Vector | list[float], dt: float) -> None:
        """Advance ``dt`` seconds with the four coil duties held."""
        decay, gain, lag_a, lag_old, creep_a, creep_old = self._step_factors(dt)
        lag_new = 1.0 - lag_a - lag_old
        st = self.state
        if type(duties) is not list:
            duties = [float(d) for d in duties]
        d0, d1, d2, d3 = duties
        total = d0 + d1 + d2 + d3
        share, heated = self._share, self.heating
        a_start, a_width = self._a_start, self._a_width
        m_finish, m_width = self._m_finish, self._m_width
        yaw_pull, pitch_pull = self._yaw, self._pitch
        cos, pi = math.cos, math.pi
        temps, fracs = st.temperature, st.fraction
        faster = self._antagonist_cooling
        before = fracs[:] if faster else fracs
        pull_yaw = pull_pitch = contracted = 0.0
        for i in range(4):
            d = duties[i]
            power = heated[i] * d / (1.0 + share * (total - d))
            if faster:
                # Heat lost faster while the antagonist contracts (at the start of the step).
                rate = 1.0 + faster * before[i ^ 1]
                decay = math.exp(-dt * rate / self._cooling)
                gain = (1.0 - decay) * self._heat_gain / rate
            temp = decay * temps[i] + gain * power
            temps[i] = temp
            # The two branches of the hysteresis, :func:`ramp` written out (it runs 8 times
            # a step, several steps a tick).
            x = (temp - a_start) / a_width
            heating = 0.0 if x <= 0.0 else 1.0 if x >= 1.0 else 0.5 - 0.5 * cos(pi * x)
            x = (temp - m_finish) / m_width
            cooling = 0.0 if x <= 0.0 else 1.0 if x >= 1.0 else 0.5 - 0.5 * cos(pi * x)
            low, high = (heating, cooling) if heating <= cooling else (cooling, heating)
            frac = fracs[i]
            frac = low if frac < low else high if frac > high else frac
            fracs[i] = frac
            pull_yaw += yaw_pull[i] * frac
            pull_pitch += pitch_pull[i] * frac
            contracted += frac
        stiffness = 1.0 + self._stiffening * contracted
        new_yaw, new_pitch = pull_yaw / stiffness, pull_pitch / stiffness
        old_yaw, old_pitch = st.target
        yaw, pitch = st.body
        body = [
            lag_a * yaw + lag_new * new_yaw + lag_old * old_yaw,
            lag_a * pitch + lag_new * new_pitch + lag_old * old_pitch,
        ]
        st.body = body
        st.target = [new_yaw, new_pitch]
        c = self._creep_gain
        if c > 0:
            creep_new = 1.0 - creep_a - creep_old
            yaw, pitch = st.creep
            creep = [
                creep_a * yaw + c * (creep_new * new_yaw + creep_old * old_yaw),
                creep_a * pitch + c * (creep_new * new_pitch + creep_old * old_pitch),
            ]
            st.creep = creep
            st.angles = [body[0] + creep[0], body[1] + creep[1]]
        else:
            st.angles = body


class _LowPass:
    """The sensor's optional on-board 2nd-order Butterworth low-pass (RBJ biquad)."""

    def __init__(self, cutoff_hz: float, rate_hz: float) -> None:
        w0 = 2.0 * math.pi * cutoff_hz / rate_hz
        alpha = math.sin(w0) / math.sqrt(2.0)
        a0 = 1.0 + alpha
        self.b = ((1 - math.cos(w0)) / 2 / a0, (1 - math.cos(w0)) / a0, (1 - math.cos(w0)) / 2 / a0)
        self.a = (-2.0 * math.cos(w0) / a0, (1.0 - alpha) / a0)
        self.state = [[0.0, 0.0], [0.0, 0.0]]

    def __call__(self, axis: int, x: float) -> float:
        s = self.state[axis]
        y = self.b[0] * x + s[0]
        s[0] = self.b[1] * x - self.a[0] * y + s[1]
        s[1] = self.b[2] * x - self.a[1] * y
        return y


class SimulatedLimb:
    """Physics behind a sensor and a link: commands arrive late, samples arrive late."""

    def __init__(
        self, params: LimbParams | None = None, *, seed: int = 0, faults: Faults | None = None
    ) -> None:
        self.params = params or LimbParams()
        self.seed = seed
        self.faults = faults or Faults()
        self.physics = LimbPhysics(self.params)
        self.reset()

    def reset(self, t: float = 0.0) -> None:
        """Back to rest at time ``t``, as if the sensor had been streaming for a while."""
        self.physics.reset()
        self._noise = _Draws(self.seed, 2, "normal")
        self._jitter_draws = _Draws(self.seed, 3, "uniform")
        self._fault_rng = np.random.default_rng([self.seed, 1])
        self._t = t
        self._start_t = t
        self._duties: list[float] = [0.0] * 4
        self._pending: deque[tuple[float, list[float]]] = deque()
        self._in_flight: deque[tuple[float, Measurement]] = deque()
        self._last_command_t = -math.inf
        self._last_arrival_t = -math.inf
        self._spikes: deque[tuple[float, float]] = deque()
        self._next_spike_t = t + self._spike_gap()
        s = self.params.sensor
        self._filter = _LowPass(s.filter_hz, s.rate_hz) if s.filter_hz > 0 else None
        self._reported = [0.0, 0.0]
        self._stall_from: tuple[float, float] | None = None
        self._dead_at = None if self.faults.dead_coil is None else t + self.faults.dead_coil_at_s
        self._sequence = 0
        self._latest = self._take_sample(t)
        self._next_sample_t = self._sample_time(1)

    @property
    def time_s(self) -> float:
        return self._t

    @property
    def true_angles_deg(self) -> Vector:
        return self.physics.state.angles_deg

    def send(self, t: float, command: Vector) -> None:
        """The host sends ``command`` (u1, u2) at ``t``; it acts after the link delay."""
        u1, u2 = command.tolist()
        u1 = -1.0 if u1 < -1.0 else 1.0 if u1 > 1.0 else u1
        u2 = -1.0 if u2 < -1.0 else 1.0 if u2 > 1.0 else u2
        link = self.params.link
        at = self._through_link(t + link.command_delay_s + self._jitter(), self._last_command_t)
        self._last_command_t = at
        self._pending.append((at, pair_duties(u1, u2)))

    def advance(self, t: float) -> None:
        """Run physics, commands and sensor samples up to time ``t``."""
        # Locals for what the loop reads every step (it runs a few times a tick).
        now, next_sample, dead_at = self._t, self._next_sample_t, self._dead_at
        pending, step = self._pending, self.physics.step
        while now < t:
            next_event = t if t <= next_sample else next_sample
            if pending and pending[0][0] < next_event:
                next_event = pending[0][0]
            if dead_at is not None and now < dead_at < next_event:
                next_event = dead_at
            dt = next_event - now
            if dt > MAX_STEP_S:
                dt = MAX_STEP_S
            if dt > 0:
                step(self._duties, dt)
                now += dt
            if dead_at is not None and now >= dead_at:
                self.physics.heating[self.faults.dead_coil or 0] = 0.0
                dead_at = self._dead_at = None
            while pending and pending[0][0] <= now:
                self._duties = pending.popleft()[1]
            if now >= next_sample:
                sample_t = next_sample
                sample = self._take_sample(sample_t)
                next_sample = self._sample_time(self._sequence)
                if not (
                    self.faults.drop_probability > 0
                    and self._fault_rng.random() < self.faults.drop_probability
                ):
                    arrival = sample_t + self.params.link.sensor_delay_s + self._jitter()
                    arrival = self._through_link(arrival, self._last_arrival_t)
                    self._last_arrival_t = arrival
                    self._in_flight.append((arrival, sample))
        self._t, self._next_sample_t = now, next_sample
        in_flight = self._in_flight
        while in_flight and in_flight[0][0] <= t:
            self._latest = in_flight.popleft()[1]

    def latest(self) -> Measurement:
        """The newest sample that has reached the host by the time last advanced to."""
        return self._latest

    # -- link -----------------------------------------------------------------------------
    def _jitter(self) -> float:
        jitter = self.params.link.jitter_s
        return self._jitter_draws.take() * jitter if jitter > 0 else 0.0

    def _spike_gap(self) -> float:
        rate = self.faults.delay_spike_rate_hz
        return float(self._fault_rng.exponential(1.0 / rate)) if rate > 0 else math.inf

    def _through_link(self, at: float, previous: float) -> float:
        """When a message due at ``at`` gets through: in order, and after any spike it hits."""
        at = max(at, previous)
        if self.faults.delay_spike_rate_hz <= 0:
            return at
        while self._next_spike_t <= at + 1.0:
            self._spikes.append((self._next_spike_t, self._next_spike_t + self.faults.spike_s))
            self._next_spike_t += self.faults.spike_s + self._spike_gap()
        while self._spikes and self._spikes[0][1] < at - 2.0:
            self._spikes.popleft()
        for start, end in self._spikes:
            if start <= at < end:
                return end
        return at

    # -- sensor ---------------------------------------------------------------------------
    def _sample_time(self, index: int) -> float:
        # From the index, not by accumulation, so sample times do not drift.
        return self._start_t + index / self.params.sensor.rate_hz

    def _take_sample(self, t: float) -> Measurement:
        s = self.params.sensor
        angles = self.physics.state.angles
        values = [angles[0], angles[1]]
        if s.noise_deg > 0:
            take, scale = self._noise.take, s.noise_deg
            values = [values[0] + scale * take(), values[1] + scale * take()]
        if self._filter is not None:
            values = [self._filter(0, values[0]), self._filter(1, values[1])]
        if s.deadzone_deg > 0:
            for axis in (0, 1):
                if abs(values[axis] - self._reported[axis]) > s.deadzone_deg:
                    self._reported[axis] = values[axis]
            values = list(self._reported)
        stall = self.faults.stall_at_s
        if stall is not None and t >= self._start_t + stall:
            if self._stall_from is None:
                self._stall_from = (values[0], values[1])
            x = (t - self._start_t - stall) / STALL_RAMP_S
            # Overshoot of about 10 % near the end of the ramp, then exactly the fault value.
            shape = 1.0 if x >= 1.0 else ramp(x) * (1.0 + 0.4 * math.sin(math.pi * x))
            values = [
                start + (fault - start) * shape
                for start, fault in zip(self._stall_from, STALL_VALUE_DEG, strict=True)
            ]
        step = s.resolution_deg
        sample = Measurement(
            t, round(values[0] / step) * step, round(values[1] / step) * step, self._sequence
        )
        self._sequence += 1
        return sample
