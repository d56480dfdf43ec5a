"""A campaign's manifest: one JSON line per trial run, in run order, in the campaign folder.

``manifest.jsonl`` says what ran, with which settings, into which file, how it ended and
the SHA-256 of its recording, so a person can read it, pandas can load it
(``pandas.read_json(folder / "manifest.jsonl", lines=True)``) and ``daq schedule --resume``
can tell what is left to do. It is rewritten whole (to a temporary file, then renamed over
the old one) when a trial starts and when it ends, so a crash leaves either the old
manifest or the new one, never half of one.

A row whose outcome is ``running`` is a trial in progress, or one the process did not live
to finish (``--resume`` marks it ``crashed``).

:func:`folder_lock` keeps two processes out of one campaign folder: whoever holds it is the
only one that runs trials there or rewrites its manifest.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import hashlib
import json
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from daq.core.errors import FolderInUseError, InputFileError, OutputError
from daq.core.files import create_temporary

MANIFEST_NAME = "manifest.jsonl"
LOCK_NAME = ".daq.lock"
"""In a campaign folder: locked while a process runs there, and names its pid."""

RUNNING = "running"
INTERRUPTED = "interrupted"
"""Ctrl-C or SIGTERM stopped the trial."""
CRASHED = "crashed"
"""A row found ``running`` when the campaign was resumed: the process ended mid-trial."""
OUTCOMES = (RUNNING, INTERRUPTED, CRASHED, "success", "abort", "link-lost", "fail")
"""``abort``, ``link-lost`` and ``fail`` are the trial's own exit statuses (a safety stop,
a link lost mid-trial, an error)."""


@dataclass(frozen=True)
class ManifestRow:
    run: int
    """The run's place in the schedule, from 1, repetitions counted (trial 2 repeated
    three times is runs 2, 3 and 4)."""
    label: str
    settings: dict[str, Any]
    """The trial's settings as recorded (``TrialSpec.to_dict``)."""
    file: str
    """The recording, relative to the campaign folder."""
    outcome: str
    reason: str
    sha256: str | None
    """Of the recording once closed; None while running or when nothing was recorded."""
    started_utc: str
    ended_utc: str | None
    set_aside: str | None = None
    """Where the recording was moved when the trial was run again (relative to the folder)."""

    def finished(self, outcome: str, reason: str, sha256: str | None) -> ManifestRow:
        return replace(self, outcome=outcome, reason=reason, sha256=sha256, ended_utc=utc_now())


def utc_now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds")


def manifest_path(folder: Path) -> Path:
    return folder / MANIFEST_NAME


def read_manifest(folder: Path) -> list[ManifestRow]:
    """The rows of ``folder``'s manifest (none if it has none); a malformed one is an error
    naming its line."""
    path = manifest_path(folder)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(path, f"cannot be read: {exc}") from None
    names = {f.name for f in fields(ManifestRow)}
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            data = json.loads(line)
            if not isinstance(data, dict) or set(data) - names:
                raise ValueError("not a manifest row")
            rows.append(ManifestRow(**data))
        except (ValueError, TypeError) as exc:
            raise InputFileError(path, f"is not a schedule manifest ({exc})", line=number) from None
    return rows


def write_manifest(folder: Path, rows: Sequence[ManifestRow]) -> None:
    """Replace the manifest with ``rows`` atomically: a reader sees the old one or this one.
    A write that fails (a full disk, a file-size limit) is an :class:`OutputError`, and the
    old manifest is left as it was."""
    make_folder(folder)
    text = "".join(json.dumps(asdict(row), sort_keys=False) + "\n" for row in rows)
    temporary: str | None = None
    try:
        handle, temporary = create_temporary(folder, ".manifest-", ".tmp")  # mode as umask
        with os.fdopen(handle, "w", encoding="utf-8") as out:
            out.write(text)
            out.flush()
            os.fsync(out.fileno())
        os.replace(temporary, manifest_path(folder))
    except OSError as exc:
        raise OutputError(
            f"{manifest_path(folder)} cannot be written: {exc.strerror or exc}"
        ) from None
    finally:
        if temporary is not None:
            Path(temporary).unlink(missing_ok=True)  # gone already once renamed


def make_folder(folder: Path) -> None:
    """``folder`` and its parents, made if missing; one that cannot be is an
    :class:`OutputError` naming it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{folder}: cannot make the folder: {exc.strerror or exc}") from None


@contextlib.contextmanager
def folder_lock(folder: Path, work: str = "a campaign") -> Iterator[None]:
    """Hold ``folder``'s advisory lock (``flock`` on :data:`LOCK_NAME`, made if missing,
    with this process's pid written in it) for the block; a folder another process holds
    is a :class:`FolderInUseError` naming that process. The kernel lets go of the lock when
    its holder ends however it ends, so a killed process leaves nothing to clean up. A
    folder made for the block and left holding only the lock file (the work was refused
    before it began) is removed again."""
    made = not folder.exists()
    make_folder(folder)
    path = folder / LOCK_NAME
    try:
        handle = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise OutputError(f"{folder}: cannot be written: {exc.strerror or exc}") from None
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(handle)
            raise FolderInUseError(
                f"{folder} is in use: daq process {holder} is running {work} there "
                f"(it holds {path}); wait for it to end, or stop it"
            ) from None
        try:
            os.ftruncate(handle, 0)
            os.pwrite(handle, f"{os.getpid()}\n".encode(), 0)
        except OSError as exc:
            raise OutputError(f"{path} cannot be written: {exc.strerror or exc}") from None
        yield
    except BaseException:
        if made and os.listdir(folder) == [LOCK_NAME]:
            path.unlink()
            folder.rmdir()
        raise
    finally:
        os.close(handle)  # lets go of the lock


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as data:
        for block in iter(lambda: data.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _holder(handle: int) -> str:
    """The pid in a lock file another process holds; it writes it just after it takes the
    lock, so an empty file is read again for a moment."""
    for _ in range(20):
        pid = os.pread(handle, 32, 0).decode(errors="replace").strip()
        if pid:
            return pid
        time.sleep(0.025)
    return "unknown"
