"""Helpers shared by the test modules of ``tests/unit/`` and ``tests/system/``: plain
functions and constants, imported as ``tests.support``. Fixtures live in ``tests/conftest.py``."""

from __future__ import annotations

import os
import signal
import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from daq.cli import main

REPO = Path(__file__).resolve().parents[1]
"""The checkout: the folder that holds ``tests/``, ``daq/`` and ``data/``."""

PYTHON = sys.executable


def paper_data_dir() -> Path:
    """The lab's raw logs: $DAQ_PAPER_DATA, else ../shared/paper-data beside the checkout."""
    return Path(os.environ.get("DAQ_PAPER_DATA", REPO.parent / "shared" / "paper-data"))


def default_sigint() -> None:
    """For ``Popen(preexec_fn=...)``: a suite started in the background has SIGINT ignored,
    and a child would inherit that and never see the Ctrl-C a test sends it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


# -- the CLI -------------------------------------------------------------------------------


@dataclass
class CliResult:
    """What ``daq ARGS`` run in-process by the ``cli`` fixture gave: exit code and output."""

    code: int
    out: str
    err: str


def daq_cli(*args: str | os.PathLike[str]) -> int:
    """``daq ARGS`` in-process, output not captured: its exit code."""
    try:
        main([str(a) for a in args])
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 1
    return 0


def assert_one_clear_line(result: CliResult, *fragments: str) -> str:
    """A failure said in one ``error:`` line holding every fragment, and no traceback."""
    assert result.code == 1, (result.code, result.err)
    lines = [line for line in result.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.err
    assert "Traceback" not in result.err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def run_cli(cli: Callable[..., CliResult], tmp_path: Path, *args: str) -> CliResult:
    """A short, quiet ``daq run --driver serial`` into ``tmp_path``."""
    return cli("run", "--driver", "serial", "-d", "0.5", "--quiet", "--out", tmp_path, *args)


# -- plots ---------------------------------------------------------------------------------

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int]:
    """A whole PNG file's width and height in pixels."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, data[:8]
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert data[-8:-4] == b"IEND"  # the whole file, not the start of one
    return width, height
