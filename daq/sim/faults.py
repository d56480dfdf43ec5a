"""Faults the simulated limb can show on purpose, so the harness's fault handling can be
exercised without hardware. Random ones draw from their own seeded stream.

Each fault is one short spec (``daq run --fault SPEC``, repeatable):

* ``stall@T`` — at T s the sensor ramps (0.3 s, with overshoot) to a fault value near
  (30°, 35°) and then repeats it exactly, as the real sensor does (FACTS);
* ``drop=P`` — each sensor sample is lost on the link with probability P;
* ``delay-spike=R`` — the link stalls R times a second on average (Poisson), each time for
  ``spike_s`` (0.4 s): samples and commands in flight wait for it;
* ``dead-coil=C@T`` — coil C (u1+, u1-, u2+ or u2-) stops heating at T s (default 0).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from daq.core.errors import ConfigError
from daq.sim.params import COILS

STALL_VALUE_DEG = (30.0, 35.0)
"""The fault value the real sensor froze at in babble runs 4-6."""
STALL_RAMP_S = 0.3
"""The ramp to the fault value before the freeze (FACTS: 0.2-0.4 s, with overshoot)."""
SPIKE_S = 0.4
"""How long one link delay spike holds messages."""
KINDS = ("stall", "drop", "delay-spike", "dead-coil")


@dataclass(frozen=True)
class Faults:
    stall_at_s: float | None = None
    drop_probability: float = 0.0
    delay_spike_rate_hz: float = 0.0
    spike_s: float = SPIKE_S
    dead_coil: int | None = None
    dead_coil_at_s: float = 0.0

    def __post_init__(self) -> None:
        if self.stall_at_s is not None and not (
            math.isfinite(self.stall_at_s) and self.stall_at_s >= 0
        ):
            raise ConfigError(f"fault stall: time must be >= 0 s, got {self.stall_at_s}")
        if not 0.0 <= self.drop_probability < 1.0:
            raise ConfigError(
                f"fault drop: probability must be in [0, 1), got {self.drop_probability}"
            )
        if not (math.isfinite(self.delay_spike_rate_hz) and self.delay_spike_rate_hz >= 0):
            raise ConfigError(
                f"fault delay-spike: rate must be >= 0 per s, got {self.delay_spike_rate_hz}"
            )
        if not (math.isfinite(self.dead_coil_at_s) and self.dead_coil_at_s >= 0):
            raise ConfigError(f"fault dead-coil: time must be >= 0 s, got {self.dead_coil_at_s}")

    @property
    def any(self) -> bool:
        return self != Faults()

    def describe(self) -> dict[str, Any]:
        out = asdict(self)
        out["dead_coil"] = None if self.dead_coil is None else COILS[self.dead_coil]
        return out

    @classmethod
    def parse(cls, specs: list[str] | tuple[str, ...] | str | None) -> Faults:
        """Faults from specs such as ``["stall@12", "drop=0.05"]``."""
        if specs is None:
            return cls()
        if isinstance(specs, str):
            specs = [specs]
        values: dict[str, Any] = {}
        for raw in specs:
            if not isinstance(raw, str):
                raise ConfigError(f"a fault must be text such as 'stall@12', got {raw!r}")
            spec = raw.strip()
            kind = spec.split("@", 1)[0].split("=", 1)[0].strip()
            if kind not in KINDS:
                raise ConfigError(
                    f"unknown fault {spec!r}; choose one of: stall@T, drop=P, delay-spike=R, "
                    "dead-coil=C@T"
                )
            if kind == "stall":
                values["stall_at_s"] = _number(spec, spec.partition("@")[2])
            elif kind == "drop":
                values["drop_probability"] = _number(spec, spec.partition("=")[2])
            elif kind == "delay-spike":
                values["delay_spike_rate_hz"] = _number(spec, spec.partition("=")[2])
            else:
                coil, _, at = spec.partition("=")[2].partition("@")
                if coil.strip() not in COILS:
                    raise ConfigError(f"fault {spec!r}: the coil must be one of {', '.join(COILS)}")
                values["dead_coil"] = COILS.index(coil.strip())
                values["dead_coil_at_s"] = _number(spec, at) if at else 0.0
        return cls(**values)


def _number(spec: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(
            f"fault {spec!r}: {text.strip() or 'nothing'!r} is not a number"
        ) from None
    if not math.isfinite(value):
        raise ConfigError(f"fault {spec!r}: the number must be finite")
    return value
