"""daq: data acquisition and benchmarking for SMA-driven soft robot limbs.

The Python API in one breath::

    import daq
    frame = daq.load("runs/trial.mcap")      # one row per tick, metadata in frame.attrs
    daq.metrics.tracking_error(frame)        # mean absolute error per axis
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.errors import DaqError

if TYPE_CHECKING:
    from daq.recording.reader import load

__all__ = ["DaqError", "load"]


def __getattr__(name: str) -> Any:
    # Imported on first use, so that the command line starts without the recording stack.
    if name == "load":
        from daq.recording.reader import load

        return load
    raise AttributeError(f"module 'daq' has no attribute {name!r}")
