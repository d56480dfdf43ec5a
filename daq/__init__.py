"""daq: data acquisition and benchmarking for SMA-driven soft robot limbs.

The Python API in one breath::

    import daq
    frame = daq.load("runs/trial.mcap")      # one row per tick, metadata in frame.attrs
    daq.analysis.metrics.tracking_error(frame)        # mean absolute error per axis
    table = daq.load_sweep("runs/sweep")     # one row per point of a daq sweep
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.core.errors import DaqError

if TYPE_CHECKING:
    from daq.campaign.sweep import load_sweep
    from daq.recording.reader import load

__all__ = ["DaqError", "load", "load_sweep"]


def __getattr__(name: str) -> Any:
    # Imported on first use, so that the command line starts without the recording stack.
    if name == "load":
        from daq.recording.reader import load

        return load
    if name == "load_sweep":
        from daq.campaign.sweep import load_sweep

        return load_sweep
    raise AttributeError(f"module 'daq' has no attribute {name!r}")
