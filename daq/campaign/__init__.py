"""Many trials: schedules and sweeps, their plans, their folders and manifests.

A schedule (``daq schedule``) runs a list of trials into a folder with a ``manifest.jsonl``;
a sweep (``daq sweep``) runs a grid or random plan of points, inline or on Dask, into Parquet
rows. Both resume, take ``--jobs`` and stop cleanly on Ctrl-C.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.core.exports import lazy_exports

if TYPE_CHECKING:
    from daq.campaign.manifest import folder_lock as folder_lock
    from daq.campaign.manifest import read_manifest as read_manifest
    from daq.campaign.schedule import load_schedule as load_schedule
    from daq.campaign.schedule import run_schedule as run_schedule
    from daq.campaign.sweep import load_plan as load_plan
    from daq.campaign.sweep import load_sweep as load_sweep
    from daq.campaign.sweep import run_sweep as run_sweep

_EXPORTS = {
    "load_schedule": "schedule",
    "run_schedule": "schedule",
    "load_plan": "sweep",
    "run_sweep": "sweep",
    "load_sweep": "sweep",
    "read_manifest": "manifest",
    "folder_lock": "manifest",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # Imported on first use, so that importing one module of the package stays cheap.
    return lazy_exports(__name__, _EXPORTS, name)
