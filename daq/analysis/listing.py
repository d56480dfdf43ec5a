"""Which recordings a report or a grid reads, in which order.

The recordings named; a folder's ``.mcap`` files below it, by name; a campaign folder's
runs as its manifest lists them. The manifest is read by the caller (the campaign layer
sits above this one) and handed in as a :data:`ManifestReader`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from daq.core.errors import RecordingError

MISSING = "its manifest lists the recording, but it is not there"


def find_recordings(paths: Iterable[Path]) -> list[Path]:
    """The recordings named, with folders expanded to the ``.mcap`` files below them."""
    return [entry.path for entry in listed_recordings(paths)]


class ManifestEntry(Protocol):
    """A row of a campaign's manifest, as :class:`daq.campaign.manifest.ManifestRow` holds
    it (read by the caller: the campaign layer sits above this one)."""

    @property
    def run(self) -> int: ...
    @property
    def label(self) -> str: ...
    @property
    def settings(self) -> Mapping[str, Any]: ...
    @property
    def file(self) -> str: ...
    @property
    def set_aside(self) -> str | None: ...


ManifestReader = Callable[[Path], Sequence[ManifestEntry]]
"""A folder's manifest rows, none for a folder that is not a campaign's."""


@dataclass(frozen=True)
class Listed:
    """A recording to report, and, for one of a campaign, its run as its manifest has it."""

    path: Path
    run: int | None = None
    label: str = ""
    seed: int | None = None
    controller: str = ""

    @property
    def caption(self) -> str:
        """``run 2 · hanus-r2 · seed 6``: the run as its manifest has it; empty for a
        recording of no campaign."""
        if self.run is None:
            return ""
        parts = [f"run {self.run}", self.label]
        if self.seed is not None:
            parts.append(f"seed {self.seed}")
        return " · ".join(part for part in parts if part)


def listed_recordings(
    paths: Iterable[Path], manifest: ManifestReader | None = None
) -> list[Listed]:
    """The recordings named. A campaign folder (one ``manifest`` finds rows in) gives the
    runs its manifest lists, grouped by controller (in the order each first ran), in run
    order within a group; any other folder, the ``.mcap`` files below it, by name."""
    found: list[Listed] = []
    for path in paths:
        rows = manifest(path) if manifest is not None and path.is_dir() else ()
        if rows:
            found.extend(campaign_runs(path, rows))
        elif path.is_dir():
            inside = sorted(path.rglob("*.mcap"))
            if not inside:
                raise RecordingError(path, "holds no .mcap recordings")
            found.extend(Listed(recording) for recording in inside)
        elif path.exists():
            found.append(Listed(path))
        else:
            raise RecordingError(path, "no such recording or folder")
    return found


def campaign_runs(folder: Path, rows: Sequence[ManifestEntry]) -> list[Listed]:
    """A campaign's current runs: per run its last row (a run done again has a row per
    attempt), none whose recording was set aside, grouped by controller, then by run."""
    latest = {row.run: row for row in rows}
    current = sorted((row for row in latest.values() if row.set_aside is None), key=_run)
    first: dict[str, int] = {}
    for row in current:
        first.setdefault(str(row.settings.get("controller", "")), row.run)
    current.sort(key=lambda row: (first[str(row.settings.get("controller", ""))], row.run))
    return [
        Listed(
            folder / row.file,
            run=row.run,
            label=row.label,
            seed=_whole_or_none(row.settings.get("seed")),
            controller=str(row.settings.get("controller", "")),
        )
        for row in current
    ]


def _run(row: ManifestEntry) -> int:
    return row.run


def _whole_or_none(value: Any) -> int | None:
    return int(value) if isinstance(value, int | float) and not isinstance(value, bool) else None
