"""Fixtures shared by ``tests/unit/`` and ``tests/system/``, and the hook that keeps the two
apart: every test under ``system/`` is marked ``system``, and a unit test may not be."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
import psutil
import pytest

from daq.cli import main
from tests.support import CliResult, daq_cli, paper_data_dir

TESTS = Path(__file__).resolve().parent
UNIT, SYSTEM = TESTS / "unit", TESTS / "system"


@pytest.hookimpl(tryfirst=True)  # before -m deselects by the marker this adds
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The folder is the marker: ``system/`` tests need real time, pseudo-terminals,
    subprocesses, signals, a C build or a real network process; ``unit/`` tests need none."""
    wrong: list[str] = []
    for item in items:
        path = item.path.resolve()
        if path.is_relative_to(SYSTEM):
            item.add_marker(pytest.mark.system)
        elif path.is_relative_to(UNIT):
            if item.get_closest_marker("system") is not None:
                wrong.append(f"{item.nodeid}: marked system but under tests/unit/ (move it)")
        elif path.is_relative_to(TESTS):
            wrong.append(f"{item.nodeid}: put the file in tests/unit/ or tests/system/")
    if wrong:
        raise pytest.UsageError(
            "tests in the wrong folder (system tests go in tests/system/, which marks them):\n  "
            + "\n  ".join(wrong)
        )


LONG_LIVED = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")
"""Helpers Python starts once and keeps for the session, whichever test first needs them."""


def _children() -> dict[int, psutil.Process]:
    found = {}
    for child in psutil.Process().children(recursive=True):
        try:
            if not any(helper in " ".join(child.cmdline()) for helper in LONG_LIVED):
                found[child.pid] = child
        except psutil.Error:  # gone while we looked: not a leak
            pass
    return found


@pytest.fixture(autouse=True)
def no_process_outlives_its_test(request: pytest.FixtureRequest) -> Iterator[None]:
    """A test may start processes (the CLI, emulators, workers) but must end them: one left
    running loads the machine, or holds a port or a folder, under the tests after it. Its
    leftovers get a grace period to exit, then are killed and fail the test."""
    before = set(_children())
    yield
    leftover = [child for pid, child in _children().items() if pid not in before]
    if not leftover:
        return
    _, alive = psutil.wait_procs(leftover, timeout=10)
    if alive:
        names = []
        for child in alive:
            try:
                names.append(f"{child.pid} ({' '.join(child.cmdline())[:120]})")
                child.kill()
            except psutil.Error:
                pass
        psutil.wait_procs(alive, timeout=5)
        pytest.fail(f"the test left processes running: {'; '.join(names)}", pytrace=False)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@pytest.fixture(autouse=True)
def signal_handlers_are_given_back() -> Iterator[None]:
    """A test (or the code it runs in this process) may take over Ctrl-C, SIGTERM or SIGHUP
    but must give them back: a handler left behind changes how every later test's trials
    and schedules stop. It is put back, and the test fails."""
    before = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, set())
    yield
    after = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    changed = [signal.Signals(s).name for s in STOP_SIGNALS if after[s] != before[s]]
    left_blocked = signal.pthread_sigmask(signal.SIG_SETMASK, mask) - mask
    for signum, handler in before.items():
        signal.signal(signum, handler)
    if changed or left_blocked:
        blocked = [signal.Signals(s).name for s in left_blocked]
        pytest.fail(
            f"the test left signal handlers changed ({', '.join(changed) or 'none'}) "
            f"or signals blocked ({', '.join(blocked) or 'none'})",
            pytrace=False,
        )


@pytest.fixture
def paper_data() -> Path:
    path = paper_data_dir()
    if not (path / "trajectories").is_dir():
        pytest.skip(f"the paper's raw logs are not at {path} (set DAQ_PAPER_DATA to point at them)")
    return path


@pytest.fixture
def cli(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> Callable[..., CliResult]:
    """Run ``daq ARGS`` in-process, as the console script would. A schedule runs its trials
    in this process (``DAQ_JOBS=1``): worker processes are for the system tests."""
    monkeypatch.setenv("DAQ_JOBS", "1")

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


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """For ``daq plot``'s tests: a figure eight, a step, a trial a sensor stall aborted, one
    cut short by a "crash", and an imported lab log (made up here), each a few seconds long,
    made once per module with ``daq run`` in-process on the virtual clock."""
    folder = tmp_path_factory.mktemp("recordings")
    made = {
        "figure8": folder / "campaign" / "a_figure8.mcap",
        "step": folder / "campaign" / "b_step.mcap",
        "stalled": folder / "campaign" / "c_stalled.mcap",
        "cut": folder / "cut.mcap",
        "imported": folder / "imported.mcap",
    }
    quiet = ("--quiet", "--out")
    assert daq_cli("run", "-t", "figure8", "-d", "4", *quiet, made["figure8"]) == 0
    step = ("-t", "step", "--step-on", "1", "--step-off", "3", "-d", "4")
    assert daq_cli("run", *step, "--kp", "0.5", *quiet, made["step"]) == 0
    stall = ("-t", "figure8", "-d", "6", "--fault", "stall@1")
    assert daq_cli("run", *stall, *quiet, made["stalled"]) == 1  # aborted, recording kept
    # A recording whose writer died mid-trial: the first two thirds of a complete one.
    whole = made["figure8"].read_bytes()
    made["cut"].write_bytes(whole[: 2 * len(whole) // 3])
    # A lab log in the format `daq import` reads: ~10 Hz, no commands, no lateness.
    t = np.arange(0.0, 4.0, 0.1)
    log = folder / "lab-log.csv"
    log.write_text("".join(f"{x:.2f},{-20 * x / 4:.3f},{10 * x / 4:.3f}\n" for x in t))
    commands = folder / "commands.csv"
    commands.write_text("".join(f"{x:.1f},{-20 * x / 4:.1f},{10 * x / 4:.1f}\n" for x in t[::2]))
    imported = ("--commands", commands, "--kp", "2", "--ki", "1.5", "--period", "4")
    assert daq_cli("import", log, *imported, "--out", made["imported"]) == 0
    return made
