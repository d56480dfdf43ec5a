"""daq: data acquisition and benchmarking for SMA-driven soft robot limbs.

The Python API in one breath::

    import daq
    frame = daq.load("runs/trial.mcap")      # one row per tick, metadata in frame.attrs
    daq.metrics.tracking_error(frame)        # mean absolute error per axis
"""

from __future__ import annotations

from daq.errors import DaqError
from daq.recording.reader import load

__all__ = ["DaqError", "load"]
