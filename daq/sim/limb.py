"""A simulated SMA limb: coil thermal lags, bending, a quantised noisy sensor, link delays.

Time is whatever the caller says it is: the limb advances its physics to the time it is
given, so it runs as fast as a virtual clock allows or in step with a wall clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from daq.safety import coil_duties
from daq.samples import Measurement, Vector
from daq.sim.params import LimbParams

MAX_STEP_S = 0.005
"""Longest physics step; shorter steps land on every command change and sensor sample."""


@dataclass
class LimbState:
    activation: Vector
    """Per coil (u1+, u1−, u2+, u2−), 0 cold to 1 fully contracted."""
    angles_deg: Vector
    """True (yaw, pitch)."""


class LimbPhysics:
    """The limb's mechanics with a held input; no sensor, no link."""

    def __init__(self, params: LimbParams) -> None:
        self.params = params
        self.gain = np.array(params.bend.gain_deg, dtype=float)
        self.state = LimbState(np.zeros(4), np.zeros(2))
        self._factors: dict[float, tuple[float, float, float]] = {}

    def reset(self) -> None:
        self.state = LimbState(np.zeros(4), np.zeros(2))

    def _decays(self, dt: float) -> tuple[float, float, float]:
        cached = self._factors.get(dt)
        if cached is None:
            a = self.params.actuators
            cached = (
                1.0 - math.exp(-dt / a.heating_time_s),
                1.0 - math.exp(-dt / a.cooling_time_s),
                1.0 - math.exp(-dt / self.params.bend.lag_s),
            )
            if len(self._factors) < 64:
                self._factors[dt] = cached
        return cached

    def step(self, duties: Vector, dt: float) -> None:
        """Advance ``dt`` seconds with the four coil duties held (exact for held inputs)."""
        heat, cool, lag = self._decays(dt)
        act = self.state.activation
        rising = duties > act
        act += (duties - act) * np.where(rising, heat, cool)
        drive = np.array([act[0] - act[1], act[2] - act[3]])
        target = self.gain @ drive
        self.state.angles_deg += (target - self.state.angles_deg) * lag


class SimulatedLimb:
    """Physics behind a sensor and a link: commands arrive late, samples arrive late."""

    def __init__(self, params: LimbParams | None = None, *, seed: int = 0) -> None:
        self.params = params or LimbParams()
        self.seed = seed
        self.physics = LimbPhysics(self.params)
        self.reset()

    def reset(self, t: float = 0.0) -> None:
        """Back to rest at time ``t``, as if the sensor had been streaming for a while."""
        self.physics.reset()
        self._rng = np.random.default_rng(self.seed)
        self._t = t
        self._duties = np.zeros(4)
        self._pending: deque[tuple[float, Vector]] = deque()
        self._in_flight: deque[tuple[float, Measurement]] = deque()
        self._sequence = 0
        self._start_t = t
        self._latest = self._take_sample(t)
        self._next_sample_t = self._sample_time(1)

    @property
    def time_s(self) -> float:
        return self._t

    @property
    def true_angles_deg(self) -> Vector:
        return self.physics.state.angles_deg.copy()

    def send(self, t: float, command: Vector) -> None:
        """The host sends ``command`` (u1, u2) at ``t``; it acts after the link delay."""
        u = np.clip(np.asarray(command, dtype=float), -1.0, 1.0)
        self._pending.append((t + self.params.link.command_delay_s, coil_duties(u)))

    def advance(self, t: float) -> None:
        """Run physics, commands and sensor samples up to time ``t``."""
        while self._t < t:
            next_event = min(t, self._next_sample_t, self._pending[0][0] if self._pending else t)
            dt = min(next_event - self._t, MAX_STEP_S)
            if dt > 0:
                self.physics.step(self._duties, dt)
                self._t += dt
            if self._pending and self._pending[0][0] <= self._t:
                self._duties = self._pending.popleft()[1]
            if self._t >= self._next_sample_t:
                sample_t = self._next_sample_t
                arrival = sample_t + self.params.link.sensor_delay_s
                self._in_flight.append((arrival, self._take_sample(sample_t)))
                self._next_sample_t = self._sample_time(self._sequence)
        while self._in_flight and self._in_flight[0][0] <= t:
            self._latest = self._in_flight.popleft()[1]

    def latest(self) -> Measurement:
        """The newest sample that has reached the host by the time last advanced to."""
        return self._latest

    def _sample_time(self, index: int) -> float:
        # From the index, not by accumulation, so sample times do not drift.
        return self._start_t + index / self.params.sensor.rate_hz

    def _take_sample(self, t: float) -> Measurement:
        s = self.params.sensor
        angles = self.physics.state.angles_deg
        noise = self._rng.normal(0.0, s.noise_deg, 2) if s.noise_deg > 0 else np.zeros(2)
        yaw, pitch = np.round((angles + noise) / s.resolution_deg) * s.resolution_deg
        sample = Measurement(t, float(yaw), float(pitch), self._sequence)
        self._sequence += 1
        return sample
