"""A simulated SMA limb: coil heating and cooling, a hysteretic transformation, antagonistic
bending, a quantised noisy sensor with an optional on-board filter, and a delaying,
jittering link — plus faults on request (:mod:`daq.sim.faults`).

The equations are stated in :mod:`daq.sim.model` and written, once, in
:mod:`daq.sim.equations`, which the compiled trial runs too. Time is whatever the caller
says it is: the limb advances its physics to the time it is given, so it runs as fast as
a virtual clock allows or in step with a wall clock. Inner loops use plain floats and
precomputed factors.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from daq.core.samples import Measurement, Vector
from daq.sim.disturbance import Disturbance
from daq.sim.equations import (
    MAX_STEP_S,
    limb_constants,
    pair_duties,
    physics_step,
    sensor_constants,
    sensor_reading,
    step_factors,
)
from daq.sim.faults import Faults
from daq.sim.params import LimbParams

__all__ = ["MAX_STEP_S", "LimbPhysics", "LimbState", "SimulatedLimb"]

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
    pose: list[float] = field(default_factory=lambda: [0.0] * 8)
    """The bend the coils pull towards, the silicone body's lagged bend, the slow creep on
    top of it and the true bend (body plus creep), each (yaw, pitch) degrees
    (:data:`daq.sim.equations.POSE`)."""

    @property
    def target(self) -> list[float]:
        return self.pose[0:2]

    @property
    def body(self) -> list[float]:
        return self.pose[2:4]

    @property
    def creep(self) -> list[float]:
        return self.pose[4:6]

    @property
    def angles(self) -> list[float]:
        return self.pose[6:8]

    @property
    def angles_deg(self) -> Vector:
        return np.array(self.pose[6:8])

    @property
    def activation(self) -> Vector:
        """The austenite fractions as an array."""
        return np.array(self.fraction)


NO_LOAD = (0.0, 0.0)
"""No external moment on the limb."""


class LimbPhysics:
    """The limb's mechanics with a held input; no sensor, no link. The step is
    :func:`daq.sim.equations.physics_step`, the one the compiled trial runs."""

    def __init__(self, params: LimbParams) -> None:
        self.params = params
        self.constants = limb_constants(params)
        self.heating = [1.0, 1.0, 1.0, 1.0]
        """Per coil 1, or 0 for a coil that has stopped heating (a fault)."""
        self.external: tuple[float, float] | None = None
        """External load (:mod:`daq.sim.disturbance`): (yaw, pitch) moment in degrees of
        passive deflection, added to the coils' pull; None (the default) adds nothing."""
        self.state = LimbState()
        self._factors: dict[float, tuple[float, float, float, float, float, float]] = {}

    @property
    def _cooling(self) -> float:
        return self.constants.cooling_s

    def reset(self) -> None:
        self.state = LimbState()
        self.heating = [1.0, 1.0, 1.0, 1.0]
        self.external = None

    def _step_factors(self, dt: float) -> tuple[float, float, float, float, float, float]:
        cached = self._factors.get(dt)
        if cached is None:
            cached = step_factors(self.constants, dt)
            if len(self._factors) < 64:
                self._factors[dt] = cached
        return cached

    def step(self, duties: Vector | list[float] | tuple[float, ...], dt: float) -> None:
        """Advance ``dt`` seconds with the four coil duties held."""
        if type(duties) is not list and type(duties) is not tuple:
            duties = [float(d) for d in duties]
        st = self.state
        physics_step(
            self.constants,
            st.temperature,
            st.fraction,
            st.pose,
            duties,
            self.heating,
            NO_LOAD if self.external is None else self.external,
            dt,
            self._step_factors(dt),
        )


class SimulatedLimb:
    """Physics behind a sensor and a link: commands arrive late, samples arrive late."""

    def __init__(
        self,
        params: LimbParams | None = None,
        *,
        seed: int = 0,
        faults: Faults | None = None,
        disturbance: Disturbance | None = None,
    ) -> None:
        self.params = params or LimbParams()
        self.seed = seed
        self.faults = faults or Faults()
        self.disturbance = disturbance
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
        self._duties: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self._pending: deque[tuple[float, tuple[float, float, float, float]]] = deque()
        self._in_flight: deque[tuple[float, Measurement]] = deque()
        self._last_command_t = -math.inf
        self._last_arrival_t = -math.inf
        self._spikes: deque[tuple[float, float]] = deque()
        self._next_spike_t = t + self._spike_gap()
        self._sensor = sensor_constants(self.params, self.faults.stall_at_s)
        self._filtered = [0.0] * 4
        self._reported = [0.0, 0.0]
        self._stall_from = [0.0, 0.0, 0.0]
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

    def external_moment(self) -> tuple[float, float]:
        """The external load's moment now, degrees of passive deflection ((0, 0) if none)."""
        if self.disturbance is None:
            return (0.0, 0.0)
        angles = self.physics.state.angles
        return self.disturbance.moment(self._t, angles[0], angles[1])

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
            # --- external load: steps end on its edges; its moment is taken at each
            # step's start, in the pose there (gravity) ---
            load = self.disturbance
            if load is not None:
                next_event = min(next_event, load.next_edge(now))
                angles = self.physics.state.angles
                self.physics.external = load.moment(now, angles[0], angles[1])
            # ---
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
        sensor = self._sensor
        angles = self.physics.state.pose
        if sensor.noise_deg > 0:
            take = self._noise.take
            noise_yaw = take()
            noise_pitch = take()
        else:
            noise_yaw = noise_pitch = 0.0
        yaw, pitch = sensor_reading(
            sensor,
            angles[6],
            angles[7],
            noise_yaw,
            noise_pitch,
            self._filtered,
            self._reported,
            self._stall_from,
            t,
            self._start_t,
        )
        sample = Measurement(t, yaw, pitch, self._sequence)
        self._sequence += 1
        return sample
