"""The simulated limb: its parameters, its equations and the paths that run them.

:class:`LimbParams` is a limb (the shipped one is fitted to the lab's logs); the streaming
:class:`SimulatedLimb` runs one tick at a time under the timing loop, :mod:`daq.sim.model`
runs whole input sequences, and :mod:`daq.sim.batch` a whole closed-loop trial in one
compiled kernel. :class:`Faults` are the faults the simulated limb can play.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.core.exports import lazy_exports

if TYPE_CHECKING:
    from daq.sim.batch import run_closed_loop as run_closed_loop
    from daq.sim.faults import Faults as Faults
    from daq.sim.limb import SimulatedLimb as SimulatedLimb
    from daq.sim.params import LimbParams as LimbParams

_EXPORTS = {
    "LimbParams": "params",
    "SimulatedLimb": "limb",
    "Faults": "faults",
    "run_closed_loop": "batch",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # Imported on first use, so that importing one module of the package stays cheap.
    return lazy_exports(__name__, _EXPORTS, name)
