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
from typing import TYPE_CHECKING, Any

import numpy as np

from daq.cli import main
from daq.sim import model
from daq.sim.params import LimbParams

if TYPE_CHECKING:
    import pandas as pd

    from daq.trial.spec import TrialSpec

REPO = Path(__file__).resolve().parents[1]
"""The checkout: the folder that holds ``tests/``, ``daq/`` and ``data/``."""

PYTHON = sys.executable


def docs_figures() -> Any:
    """``docs/hooks/figures.py``, the hook that puts the code's figures into the docs: a
    script beside the docs, not a package, so it is loaded from its path."""
    import importlib.util

    path = REPO / "docs" / "hooks" / "figures.py"
    spec = importlib.util.spec_from_file_location("docs_figures", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
    """Babble-like logs made by the model itself, with sensor noise (a CSV pair is read as
    a babble run: simulated at the babble runs' thermal speed, ``babble=True``)."""
    rng = np.random.default_rng(number)
    times = np.cumsum(rng.uniform(0.1, 0.4, int(seconds / 0.25) + 10))
    commands = rng.uniform(-1, 1, (len(times), 2))
    out_t = np.arange(0.05, seconds, 0.1)
    params = params or LimbParams()
    y = model.simulate(params, times, commands, out_t, babble=True)
    # An unknown rest offset, relaxing as the plant says from the last sample before the
    # first command (where daq.model.fit.place starts it).
    start = out_t[out_t < times[0]].max(initial=out_t[0])
    left = np.exp(-params.bend.offset_relax_per_s * np.maximum(out_t - start, 0.0))
    y += rng.normal(0, 0.3, y.shape) + np.outer(left, [-9.0, 18.0])
    u_path, y_path = (
        tmp_path / f"pwm_babble{number}.csv",
        tmp_path / f"pwm-babble-output-{number}.csv",
    )
    np.savetxt(u_path, np.column_stack([times, commands]), delimiter=",", fmt="%.5f")
    np.savetxt(y_path, np.column_stack([out_t, y]), delimiter=",", fmt="%.4f")
    return u_path, y_path


# -- recordings made up sample by sample ---------------------------------------------------


def write_recording(
    path: Path,
    spec: TrialSpec,
    measured: Callable[[float, np.ndarray], tuple[float, float]],
    *,
    saturated_share: float = 0.0,
    exit_status: str = "success",
) -> Path:
    """A recording of ``spec``'s trial with made-up measurements: its reference as ``spec``
    describes it, ``measured(t, reference)`` the (yaw, pitch) at each tick, and the first
    ``saturated_share`` of the ticks flagged saturated (the commands are a constant 0.5)."""
    from daq.core.samples import Outcome, TickSample
    from daq.recording.writer import McapRecorder

    reference = spec.make_reference()
    ticks = round(spec.duration_s * spec.rate_hz)
    recorder = McapRecorder(path)
    recorder.start(
        {
            "spec": spec.to_dict(),
            "reference": reference.describe(),
            "loop": {"rate_hz": spec.rate_hz, "duration_s": spec.duration_s},
        }
    )
    for tick in range(ticks):
        t = tick / spec.rate_hz
        r = reference(t)
        yaw, pitch = measured(t, r)
        recorder.sample(
            TickSample(
                tick, t, 0.0, float(r[0]), float(r[1]), yaw, pitch, t, tick,
                0.5, 0.5, 0.5, 0.5, tick < saturated_share * ticks, 0,
            )
        )  # fmt: skip
    end_s = (ticks - 1) / spec.rate_hz
    recorder.stop(Outcome(exit_status, "made up", ticks, 0, 0.0, end_s))
    return path


# -- controller plug-ins -------------------------------------------------------------------

EXAMPLE_PLUGIN = "daq-example-controller"
"""The test plug-in package (tests/plugins/daq-example-controller), which the test
sessions install; its entry point registers :data:`EXAMPLE_CONTROLLER`."""

EXAMPLE_CONTROLLER = "feedforward-p"


def require_example_plugin() -> str:
    """The test plug-in's installed version; fails (never skips) when it is not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(EXAMPLE_PLUGIN)
    except PackageNotFoundError:
        import pytest

        pytest.fail(
            f"the test plug-in {EXAMPLE_PLUGIN} is not installed: run the tests with "
            f"`nox -s tests`, or install it with "
            f"`pip install -e tests/plugins/{EXAMPLE_PLUGIN}`"
        )


@dataclass(frozen=True)
class FakePackage:
    """The distribution a :class:`FakeEntryPoint` comes from."""

    name: str
    version: str


@dataclass(frozen=True)
class FakeEntryPoint:
    """An entry point of a package that is not installed: ``value`` is imported as a real
    entry point's is (``module:attribute``), so a missing module fails as it would."""

    name: str
    value: str
    dist: FakePackage | None = FakePackage("daq-broken-controller", "9.9")

    def load(self) -> object:
        from importlib.metadata import EntryPoint

        return EntryPoint(self.name, self.value, "daq.controllers").load()


# -- sweeps --------------------------------------------------------------------------------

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

SWEEP_TIMING = ("trial_wall_s", "task_wall_s", "worker")
"""The columns of a sweep's table that say when and where a trial ran, not what it gave."""


def run_tiny_sweep(out: Path) -> Path:
    """:data:`TINY_SWEEP` run in this process into ``out``."""
    from daq.campaign.sweep import InlineExecutor, parse_plan, run_sweep

    run_sweep(parse_plan(TINY_SWEEP, "tiny", "tiny.toml"), out, InlineExecutor())
    return out


def sweep_results(frame: pd.DataFrame) -> pd.DataFrame:
    """A sweep's table without :data:`SWEEP_TIMING`: what must be equal wherever it ran."""
    timing = [column for column in SWEEP_TIMING if column in frame.columns]
    return frame.drop(columns=timing).reset_index(drop=True)
