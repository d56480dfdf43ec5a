"""Recordings: the MCAP layout every trial is written in, and reading it back.

:class:`McapRecorder` is the subscriber that writes a trial; :func:`load` reads a recording
into a pandas frame (one row per tick, the trial's configuration in ``frame.attrs``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.core.exports import lazy_exports

if TYPE_CHECKING:
    from daq.recording.reader import load as load
    from daq.recording.reader import read_raw as read_raw
    from daq.recording.writer import McapRecorder as McapRecorder

_EXPORTS = {
    "McapRecorder": "writer",
    "load": "reader",
    "read_raw": "reader",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # Imported on first use, so that importing one module of the package stays cheap.
    return lazy_exports(__name__, _EXPORTS, name)
