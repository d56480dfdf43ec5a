"""The simulated limb behind the host firmware (daq-limb), one line at a time on stdin/stdout.

daq-limb runs the C core and this process runs daq's own model of the limb
(``daq.sim.limb.SimulatedLimb``: coils, transformation, bending, the quantised sensor and its
link delays), so the compiled firmware and the Python emulator can be compared on one limb.

    -> ready <sensor_hz>                 once, at start
    <- s <ms>                            advance to <ms> since boot; the newest sample:
    -> <sequence> <time_us> <yaw> <pitch>    angles in 1/32 degree, -32768: no reading
    <- u <ms> <u1> <u2>                  the coils' duties from <ms> on, 1/10000

End of input ends it.
"""

from __future__ import annotations

import argparse
import math
import sys

INVALID = -32768


def counts(degrees: float) -> int:
    if not math.isfinite(degrees):
        return INVALID
    value = round(degrees * 32)
    return value if -0x7FFF <= value <= 0x7FFF else INVALID


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plant", help="a plant parameter file (JSON)")
    args = parser.parse_args()
    out = sys.stdout
    try:
        import numpy as np

        from daq.core.errors import DaqError
        from daq.sim.limb import SimulatedLimb
        from daq.sim.params import LimbParams
    except ImportError as exc:  # told to daq-limb, which says it in one line
        out.write(f"error {sys.executable} cannot import {exc.name} (is daq installed in it?)\n")
        return 1
    try:
        params = LimbParams.load(args.plant) if args.plant else LimbParams()
    except DaqError as exc:  # names the file already
        out.write(f"error {exc}\n")
        return 1
    except (OSError, ValueError) as exc:
        out.write(f"error --plant {args.plant}: {exc}\n")
        return 1
    limb = SimulatedLimb(params, seed=args.seed)
    limb.reset(0.0)
    out.write(f"ready {round(params.sensor.rate_hz)}\n")
    out.flush()
    for line in sys.stdin:
        parts = line.split()
        if not parts:
            continue
        now = int(parts[1]) / 1000.0
        limb.advance(now)
        if parts[0] == "s":
            m = limb.latest()
            time_us = round(m.time_s * 1e6) & 0xFFFFFFFF
            out.write(f"{m.sequence} {time_us} {counts(m.yaw_deg)} {counts(m.pitch_deg)}\n")
            out.flush()
        elif parts[0] == "u":
            limb.send(now, np.array([int(parts[2]), int(parts[3])]) / 10000.0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
