from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from daq.cli import main

REPO = Path(__file__).resolve().parents[1]


def paper_data_dir() -> Path:
    """The lab's raw logs: $DAQ_PAPER_DATA, else ../shared/paper-data beside the checkout."""
    return Path(os.environ.get("DAQ_PAPER_DATA", REPO.parent / "shared" / "paper-data"))


@pytest.fixture
def paper_data() -> Path:
    path = paper_data_dir()
    if not (path / "trajectories").is_dir():
        pytest.skip(f"the paper's raw logs are not at {path} (set DAQ_PAPER_DATA to point at them)")
    return path


@dataclass
class CliResult:
    code: int
    out: str
    err: str


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Callable[..., CliResult]:
    """Run ``daq ARGS`` in-process, as the console script would."""

    def invoke(*args: str | os.PathLike[str]) -> CliResult:
        argv: Sequence[str] = [str(a) for a in args]
        code = 0
        try:
            main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        captured = capsys.readouterr()
        return CliResult(code, captured.out, captured.err)

    return invoke


PYTHON = sys.executable


def default_sigint() -> None:
    """For ``Popen(preexec_fn=...)``: a suite started in the background has SIGINT ignored,
    and a child would inherit that and never see the Ctrl-C a test sends it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
