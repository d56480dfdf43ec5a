"""Output files written whole: into a temporary file beside the target, renamed over it
once complete, so a reader sees the old file or the new one and a failure leaves neither
half-written. The file gets the mode a plain ``open()`` would give it (0666 less the
umask), not the private 0600 of :func:`tempfile.mkstemp`: what is renamed into place is an
ordinary output file, readable as a recording written directly is.

Also the check every file-writing option makes before any work: its folder must exist and
be a folder (it is not created on the fly, so a typing slip is not a new folder).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from daq.core.errors import ConfigError

_TRIES = 100


def create_temporary(folder: Path | str, prefix: str, suffix: str) -> tuple[int, str]:
    """A new, empty file in ``folder`` named ``prefix…suffix``, opened for writing: its
    descriptor and path, as :func:`tempfile.mkstemp` gives them, but with the umask's mode."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(_TRIES):
        path = os.path.join(folder, f"{prefix}{os.urandom(6).hex()}{suffix}")
        try:
            return os.open(path, flags, 0o666), path  # the kernel applies the umask
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name in {folder}")


@contextlib.contextmanager
def written_whole(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write (the file exists, empty); renamed to
    ``path`` when the block ends, removed if it raises."""
    handle, temporary = create_temporary(path.parent, f".{path.name}.", ".part")
    os.close(handle)
    try:
        yield Path(temporary)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_text_whole(path: Path, text: str) -> None:
    """``text`` as ``path``'s whole content (UTF-8), through :func:`written_whole`."""
    with written_whole(path) as temporary:
        temporary.write_text(text, encoding="utf-8")


def check_folders_above(path: Path, *, option: str = "--out") -> None:
    """Refuse an output path under a file (``/etc/passwd/x.mcap``): no folder can be made
    there, whatever else is wrong with it."""
    for above in path.parents:
        if above.exists():
            if not above.is_dir():
                raise ConfigError(f"{option} {path}: {above} is a file, not a folder")
            return


def check_output_file(path: Path, *, option: str = "--out") -> None:
    """Refuse, as one clear :class:`ConfigError`, an output file that cannot be written:
    a folder given as the file, a folder that does not exist (or is a file), or one this
    process may not write in."""
    folder = path.parent
    if path.is_dir():
        raise ConfigError(f"{option} {path} is a folder; give the file's name")
    check_folders_above(path, option=option)
    if not folder.is_dir():
        raise ConfigError(f"{option} {path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {path}: the folder {folder} is not writable")
