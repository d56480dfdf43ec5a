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

import numpy as np

from daq.cli import main
from daq.sim import model
from daq.sim.params import LimbParams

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


def synthetic_run(
    tmp_path: Path, number: int, seconds: float = 15.0, params: LimbParams | None = None
) -> tuple[Path, Path]:
    """Babble-like logs made by the model itself, with sensor noise."""
    rng = np.random.default_rng(number)
    times = np.cumsum(rng.uniform(0.1, 0.4, int(seconds / 0.25) + 10))
    commands = rng.uniform(-1, 1, (len(times), 2))
    out_t = np.arange(0.05, seconds, 0.1)
    y = model.simulate(params or LimbParams(), times, commands, out_t)
    y += rng.normal(0, 0.3, y.shape) + np.array([-9.0, 18.0])  # an unknown rest offset
    u_path, y_path = (
        tmp_path / f"pwm_babble{number}.csv",
        tmp_path / f"pwm-babble-output-{number}.csv",
    )
    np.savetxt(u_path, np.column_stack([times, commands]), delimiter=",", fmt="%.5f")
    np.savetxt(y_path, np.column_stack([out_t, y]), delimiter=",", fmt="%.4f")
    return u_path, y_path


# -- sweeps --------------------------------------------------------------------------------

from typing import TYPE_CHECKING  # noqa: E402 -- pandas only for the annotations below

TINY_SWEEP = """
[trial]
controller = "svd-hanus"
reference = "paper"
period_s = 3
duration_s = 3
[grid]
kp = [0.5, 1.0, 4.0]
ki = [0.5, 1.5]
[random]
samples = 2
seed = { integers = [0, 1000] }
[stability]
beta = "dynamics"
"""
"""12 three-second svd-hanus trials over K_P × K_I × two seeds, with β (paper's w(s)), which
crosses 1 between K_P 1.0 and 4.0."""

if TYPE_CHECKING:
    import pandas as pd

SWEEP_TIMING = ("trial_wall_s", "task_wall_s", "worker")
"""The columns of a sweep's table that say when and where a trial ran, not what it gave."""


def run_tiny_sweep(out: Path) -> Path:
    """:data:`TINY_SWEEP` run in this process into ``out``."""
    from daq.sweep import InlineExecutor, parse_plan, run_sweep

    run_sweep(parse_plan(TINY_SWEEP, "tiny", "tiny.toml"), out, InlineExecutor())
    return out


def sweep_results(frame: pd.DataFrame) -> pd.DataFrame:
    """A sweep's table without :data:`SWEEP_TIMING`: what must be equal wherever it ran."""
    timing = [column for column in SWEEP_TIMING if column in frame.columns]
    return frame.drop(columns=timing).reset_index(drop=True)
