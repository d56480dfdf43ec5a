"""daq: data acquisition and benchmarking for SMA-driven soft robot limbs.

The Python API in one breath::

    import daq
    frame = daq.load("runs/trial.mcap")      # one row per tick, metadata in frame.attrs
    daq.metrics.tracking_error(frame)        # mean absolute error per axis
    table = daq.load_sweep("runs/sweep")     # one row per point of a daq sweep
"""

from __future__ import annotations

from daq.errors import DaqError
from daq.recording.reader import load
from daq.sweep import load_sweep

__all__ = ["DaqError", "load", "load_sweep"]
