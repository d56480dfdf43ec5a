"""Rest between trials on a real limb: its coils warm up, and cool only with time.

A simulated limb (even on the wall clock) starts every trial cold and at rest, and a replay
has no coils: only real limbs rest by default (:data:`HARDWARE_REST_S`), and only they wait
for their rest pose (``rest_until_within_deg``) before a trial.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from daq.campaign.trials import PlannedTrial

if TYPE_CHECKING:
    from daq.core.clock import Clock
    from daq.core.driver import Driver
    from daq.trial.spec import TrialSpec

log = logging.getLogger(__name__)

HARDWARE_REST_S = 30.0
"""Between trials on a real limb: several of the coils' cooling time constants (1-5 s)."""

REAL_LIMB_DRIVERS = frozenset({"serial", "ble"})
"""Drivers with coils that warm up: only their trials rest (a simulated limb, even on the
wall clock, starts every trial cold and at rest; a replay has no coils)."""


def rest_seconds(rest_s: float | None, spec: TrialSpec) -> float:
    """The rest before a trial: ``--rest`` if given, else cooling time on a real limb only."""
    if rest_s is not None:
        return rest_s
    return HARDWARE_REST_S if spec.driver in REAL_LIMB_DRIVERS else 0.0


def rest(seconds: float, sleep: Callable[[float], None]) -> None:
    if seconds > 0:
        log.info("resting %g s so the coils cool", seconds)
        sleep(seconds)


def wait_for_rest_pose_of(
    planned: PlannedTrial, open_limb: Callable[[TrialSpec], tuple[Driver, Clock]]
) -> None:
    within = planned.keys.rest_until_within_deg
    if within is None:
        return
    if planned.spec.driver not in REAL_LIMB_DRIVERS:
        log.info("the simulated limb starts every trial at rest: no wait for the rest pose")
        return
    driver, clock = open_limb(planned.spec)
    log.info("waiting (coils off) until the limb is within %g deg of rest", within)
    pose = asyncio.run(wait_for_rest_pose(driver, clock, within, planned.keys.rest_timeout_s))
    if pose.reached:
        log.info("at rest after %.1f s (%s)", pose.waited_s, pose.pose)
    else:
        log.warning(
            "the limb is still at %s after %g s (rest_timeout_s), more than %g deg from "
            "rest; starting %s anyway",
            pose.pose,
            pose.waited_s,
            within,
            planned.name,
        )


@dataclass(frozen=True)
class RestPose:
    """How waiting for the rest pose ended."""

    reached: bool
    waited_s: float
    yaw_deg: float
    pitch_deg: float

    @property
    def pose(self) -> str:
        return f"yaw {self.yaw_deg:.1f} deg, pitch {self.pitch_deg:.1f} deg"


REST_POLL_S = 0.1
"""How often the rest-pose wait reads the sensor (and re-commands the coils off)."""


async def wait_for_rest_pose(
    driver: Driver,
    clock: Clock,
    within_deg: float,
    timeout_s: float,
    *,
    poll_s: float = REST_POLL_S,
) -> RestPose:
    """Connect ``driver`` and read its sensor every ``poll_s`` until both axes are within
    ``within_deg`` of 0, or ``timeout_s`` has passed; every poll commands the coils off, and
    the driver is closed (coils off) however the wait ends."""
    import numpy as np

    off = np.zeros(2)
    await driver.connect()
    try:
        start = clock.now()
        polls = 0
        while True:
            await driver.send(off)
            sample = await driver.read()
            waited = clock.now() - start
            reached = max(abs(sample.yaw_deg), abs(sample.pitch_deg)) <= within_deg
            if reached or waited >= timeout_s:
                return RestPose(reached, waited, sample.yaw_deg, sample.pitch_deg)
            polls += 1
            await clock.sleep_until(start + polls * poll_s)  # absolute: no drift
    finally:
        await driver.close()


def open_limb(spec: TrialSpec) -> tuple[Driver, Clock]:
    from daq.core.clock import WallClock
    from daq.drivers import make_driver

    clock = WallClock()
    return make_driver(spec.driver, clock, spec.driver_options, spec.seed), clock
