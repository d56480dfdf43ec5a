"""``daq schedule`` as a process: Ctrl-C, SIGTERM and SIGHUP mid-trial or between trials
then ``--resume``, a full disk, two processes on one folder, and the rest-pose wait on the
emulated limb over a real pseudo-terminal. Every process a test starts is killed (its whole
group) when the test ends, however it ends."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import daq
from daq.campaign.manifest import read_manifest, sha256_of, write_manifest
from daq.campaign.schedule import load_schedule, run_schedule
from daq.core.errors import InterruptedByUserError
from daq.emulator.firmware import LimbFirmware
from daq.emulator.pty import PtyEmulator
from tests.support import PYTHON, CliResult, default_sigint

PLAN = """\
[defaults]
controller = "svd-pi"
reference = "step"
step_on_s = 0.5
step_off_s = 1.5
duration_s = 2

[[trial]]
label = "first"

[[trial]]
label = "slow"
realtime = true      # on the wall clock, so a Ctrl-C lands mid-trial
duration_s = 8

[[trial]]
label = "last"
"""


def manifest_rows(folder: Path) -> list[dict[str, object]]:
    path = folder / "manifest.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@contextlib.contextmanager
def started(command: list[str], **options: object) -> Iterator[subprocess.Popen[str]]:
    """``command`` running in a process group of its own (as a terminal's foreground job),
    the whole group killed when the block ends, so nothing outlives the test."""
    proc = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
        start_new_session=True,
        **options,  # type: ignore[call-overload]
    )
    try:
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()


def wait_until(condition: Callable[[], bool], proc: subprocess.Popen[str], what: str) -> None:
    """Poll ``condition`` until it holds; the process must not end meanwhile. The deadline is
    only against a hang: a loaded machine takes as long as it takes."""
    deadline = time.monotonic() + 240
    while not condition():
        assert proc.poll() is None, f"ended before {what}: {proc.communicate()[1]}"
        assert time.monotonic() < deadline, f"no sign of {what}"
        time.sleep(0.05)


def recording_grows(path: Path) -> Callable[[], bool]:
    """True once ``path`` has grown past its size when first seen: a trial's samples are
    being written, so it has started ticking (not just opened its file)."""
    first: list[int] = []

    def grown() -> bool:
        if not path.exists():
            return False
        size = path.stat().st_size
        first[:] = first or [size]
        return size > first[0]

    return grown


def test_ctrl_c_mid_trial_then_resume_runs_every_trial_once(tmp_path: Path) -> None:
    plan, folder = tmp_path / "plan.toml", tmp_path / "campaign"
    plan.write_text(PLAN)
    command = [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder)]
    with started(command) as proc:

        def slow_recording() -> Path | None:
            rows = [row for row in manifest_rows(folder) if row["label"] == "slow"]
            return folder / str(rows[0]["file"]) if rows else None

        wait_until(lambda: slow_recording() is not None, proc, "the slow trial's row")
        path = slow_recording()
        assert path is not None
        wait_until(recording_grows(path), proc, "the slow trial ticking")  # 1 s into its 8 s
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
    assert [(r["label"], r["outcome"]) for r in manifest_rows(folder)] == [
        ("first", "success"),
        ("slow", "interrupted"),
    ]
    first = manifest_rows(folder)[0]

    resumed = subprocess.run(
        [*command, "--resume"], capture_output=True, text=True, timeout=120, check=False
    )
    assert resumed.returncode == 0, resumed.stderr
    rows = read_manifest(folder)
    assert [(row.label, row.outcome) for row in rows] == [
        ("first", "success"),
        ("slow", "interrupted"),
        ("slow", "success"),
        ("last", "success"),
    ]
    assert rows[0].started_utc == first["started_utc"]  # not run again
    assert rows[1].set_aside is not None
    partial = folder / rows[1].set_aside
    assert sha256_of(partial) == rows[1].sha256
    for row in (rows[0], rows[2], rows[3]):
        assert sha256_of(folder / row.file) == row.sha256
    rerun = daq.load(folder / rows[2].file)  # the rerun ran its whole 8 s (a loaded
    assert rerun["time_s"].iloc[-1] >= 7.9  # machine may skip ticks, not end early)
    assert rerun.attrs["outcome"]["exit_status"] == "success"


@pytest.fixture
def emulator() -> Iterator[PtyEmulator]:
    limb = PtyEmulator(LimbFirmware()).start()
    yield limb
    limb.stop()


def test_a_real_limb_waits_for_its_rest_pose_between_trials(
    cli: Callable[..., CliResult], emulator: PtyEmulator, tmp_path: Path
) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(
        f"""\
[defaults]
driver = "serial"
port = "{emulator.path}"
controller = "svd-pi"
reference = "step"
step_on_s = 0.1
duration_s = 1.5

[[trial]]
label = "first"

[[trial]]
label = "second"
rest_until_within_deg = 5
rest_timeout_s = 60
"""
    )
    result = cli("schedule", plan, "--out", tmp_path / "runs", "--rest", "0")
    assert result.code == 0, result.err
    assert "waiting (coils off) until the limb is within 5 deg of rest" in result.err
    assert "at rest after" in result.err
    rows = read_manifest(tmp_path / "runs")
    assert [(row.label, row.outcome) for row in rows] == [
        ("first", "success"),
        ("second", "success"),
    ]
    start = daq.load(tmp_path / "runs" / rows[1].file).iloc[0]
    assert max(abs(start["yaw_deg"]), abs(start["pitch_deg"])) <= 6.0
    assert not emulator.firmware.applied.any()


PARALLEL_PLAN = """\
[defaults]
controller = "svd-hanus"
reference = "figure8"
duration_s = 6

[[trial]]
label = "a"
kp = 0.5

[[trial]]
label = "b"
repeat = 2

[[trial]]
label = "c"
kp = 1.0
faults = ["drop=0.05"]
"""


def test_jobs_gives_the_campaign_a_sequential_run_gives(tmp_path: Path) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(PARALLEL_PLAN)
    frames = {}
    for jobs in ("1", "2"):
        folder = tmp_path / f"jobs{jobs}"
        result = subprocess.run(
            [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder), "--jobs", jobs],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        assert result.returncode == 0, result.stderr
        assert "Traceback" not in result.stderr
        rows = read_manifest(folder)
        assert [(row.run, row.label, row.outcome) for row in rows] == [
            (1, "a", "success"),
            (2, "b-r1", "success"),
            (3, "b-r2", "success"),
            (4, "c", "success"),
        ]
        for row in rows:
            assert sha256_of(folder / row.file) == row.sha256
        shown = [line.split()[0] for line in result.stdout.split(f"{folder}\n", 1)[1].splitlines()]
        assert [name for name in shown if name.endswith(".mcap")] == [row.file for row in rows]
        frames[jobs] = [daq.load(folder / row.file) for row in rows]
    for one, two in zip(
        frames["1"], frames["2"], strict=True
    ):  # the same trials, sample for sample
        columns = ["time_s", "yaw_deg", "pitch_deg", "u1", "u2"]
        assert one[columns].equals(two[columns])


LONG_PLAN = """\
[defaults]
reference = "figure8"
duration_s = 20000     # simulated: long enough to be mid-trial when Ctrl-C comes

[[trial]]
label = "a"

[[trial]]
label = "b"

[[trial]]
label = "c"
"""


@pytest.mark.parametrize("by", ["ctrl-c", "sigterm", "sighup"])
def test_an_interrupt_with_jobs_ends_every_running_trial_cleanly(tmp_path: Path, by: str) -> None:
    plan, folder = tmp_path / "plan.toml", tmp_path / "campaign"
    plan.write_text(LONG_PLAN)
    command = [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder), "--jobs", "2"]
    with started(command) as proc:
        wait_until(lambda: len(manifest_rows(folder)) == 2, proc, "two trials handed out")
        for row in manifest_rows(folder):
            wait_until(recording_grows(folder / str(row["file"])), proc, f"{row['label']} ticking")
        if by == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: to the workers too
        else:  # as kill does: to the schedule's process alone
            proc.send_signal(signal.SIGTERM if by == "sigterm" else signal.SIGHUP)
        _, err = proc.communicate(timeout=240)
    assert proc.returncode == {"ctrl-c": 130, "sigterm": 143, "sighup": 129}[by], err
    assert "Traceback" not in err and "--resume" in err
    rows = manifest_rows(folder)
    assert [(row["label"], row["outcome"]) for row in rows] == [
        ("a", "interrupted"),
        ("b", "interrupted"),
    ]
    for row in rows:
        frame = daq.load(folder / str(row["file"]))
        assert frame.attrs["complete"] is True
        assert "actuators" in [event["kind"] for event in frame.attrs["events"]]
        assert 0 < len(frame) < 2_000_000


EARLY_STOP_PLAN = """\
[defaults]
controller = "svd-pi"
reference = "step"
step_on_s = 0.1
step_off_s = 1.9
duration_s = 2

[[trial]]
label = "a"
safety = { angle_limit_deg = 5.0 }   # the step goes beyond it: a safety stop

[[trial]]
label = "b"
duration_s = 60      # still running when "a" stops

[[trial]]
label = "c"
"""


def test_a_trial_that_ends_early_with_jobs_stops_the_schedule(tmp_path: Path) -> None:
    # Trials already running when one stops are finished and recorded; none starts after.
    plan = tmp_path / "plan.toml"
    plan.write_text(EARLY_STOP_PLAN)
    folder = tmp_path / "runs"
    result = subprocess.run(
        [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder), "--jobs", "2"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert "angle limit" in result.stderr and "--resume" in result.stderr
    rows = read_manifest(folder)
    assert [(row.label, row.outcome) for row in rows] == [("a", "abort"), ("b", "success")]
    assert sorted(path.name for path in folder.glob("*.mcap")) == sorted(row.file for row in rows)


@pytest.mark.skipif(
    len(os.sched_getaffinity(0)) < 2 if hasattr(os, "sched_getaffinity") else True,
    reason="side-by-side trials need two CPUs",
)
def test_a_simulated_schedule_runs_its_trials_side_by_side_by_default(tmp_path: Path) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(PARALLEL_PLAN)
    folder = tmp_path / "runs"
    env = {key: value for key, value in os.environ.items() if key != "DAQ_JOBS"}
    result = subprocess.run(
        [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env=env,
    )
    assert result.returncode == 0, result.stderr
    rows = read_manifest(folder)
    assert [row.outcome for row in rows] == ["success"] * 4
    # The second trial was handed to a worker before the first one ended.
    assert rows[0].ended_utc is not None
    assert rows[1].started_utc < rows[0].ended_utc


REALTIME_PLAN = """\
[defaults]
controller = "svd-pi"
reference = "figure8"
realtime = true      # on the wall clock, so a signal lands mid-trial
duration_s = 6

[[trial]]
label = "a"

[[trial]]
label = "b"
"""


def test_sighup_mid_trial_ends_the_schedule_as_sigterm_does(tmp_path: Path) -> None:
    # An SSH link that drops: the trial stops safely, its row says so, exit 129.
    plan, folder = tmp_path / "plan.toml", tmp_path / "campaign"
    plan.write_text(REALTIME_PLAN)
    command = [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder)]
    with started(command) as proc:
        wait_until(lambda: len(manifest_rows(folder)) == 1, proc, "the first trial's row")
        wait_until(recording_grows(folder / str(manifest_rows(folder)[0]["file"])), proc, "ticking")
        proc.send_signal(signal.SIGHUP)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 129, err
    assert "Traceback" not in err and "--resume" in err
    rows = read_manifest(folder)
    assert [(row.label, row.outcome) for row in rows] == [("a", "interrupted")]
    frame = daq.load(folder / rows[0].file)
    assert frame.attrs["complete"] is True
    assert "actuators" in [event["kind"] for event in frame.attrs["events"]]
    assert frame.attrs["outcome"]["reason"] == "interrupted (SIGHUP)"


def test_sighup_ends_daq_run_safely_with_129(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    command = [PYTHON, "-m", "daq", "run", "--realtime", "-d", "30", "--out", str(out)]
    with started(command) as proc:
        wait_until(recording_grows(out), proc, "the trial ticking")
        proc.send_signal(signal.SIGHUP)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 129, err
    assert "Traceback" not in err
    frame = daq.load(out)
    assert frame.attrs["complete"] is True
    assert frame["time_s"].iloc[-1] < 29
    assert "actuators" in [event["kind"] for event in frame.attrs["events"]]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_in_a_rest_is_one_line_with_the_resume_hint(
    tmp_path: Path, signum: signal.Signals
) -> None:
    plan, folder = tmp_path / "plan.toml", tmp_path / "campaign"
    plan.write_text(REALTIME_PLAN.replace("duration_s = 6", "duration_s = 1"))
    command = [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder), "--rest", "600"]
    with started(command) as proc:
        wait_until(
            lambda: [row["outcome"] for row in manifest_rows(folder)] == ["success"],
            proc,
            "the first trial's end",
        )
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, err
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "between trials" in lines[0] and "--resume" in lines[0], err
    assert "Traceback" not in err
    assert [row.outcome for row in read_manifest(folder)] == ["success"]


def file_size_limit(kib: int) -> Callable[[], None]:
    def limit() -> None:
        default_sigint()
        resource.setrlimit(resource.RLIMIT_FSIZE, (kib * 1024, kib * 1024))

    return limit


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_a_file_size_limit_is_one_clear_line_with_or_without_workers(
    tmp_path: Path, jobs: str
) -> None:
    # The manifest fits under the limit; the recordings do not.
    plan, folder = tmp_path / "plan.toml", tmp_path / "campaign"
    plan.write_text(PARALLEL_PLAN)
    result = subprocess.run(
        [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder), "--jobs", jobs],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        preexec_fn=file_size_limit(8),
    )
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "cannot be written: File too large" in lines[0], lines
    rows = read_manifest(folder)
    assert rows and all(row.outcome == "fail" for row in rows)


def test_a_second_process_on_a_campaign_folder_is_refused_and_a_dead_ones_lock_taken_over(
    tmp_path: Path,
) -> None:
    plan, folder = tmp_path / "plan.toml", tmp_path / "campaign"
    plan.write_text(REALTIME_PLAN.replace("duration_s = 6", "duration_s = 60"))
    command = [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder)]
    with started(command) as first:
        wait_until(lambda: len(manifest_rows(folder)) == 1, first, "the first trial's row")
        second = subprocess.run(
            [*command, "--resume"], capture_output=True, text=True, timeout=120, check=False
        )
        assert second.returncode == 1, second.stderr
        lines = [line for line in second.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and f"daq process {first.pid} is running" in lines[0], lines
        assert [row["outcome"] for row in manifest_rows(folder)] == ["running"]
        os.killpg(first.pid, signal.SIGKILL)  # dies holding the lock
        first.wait(timeout=60)
    # The kernel let go of the dead process's lock: the next process takes it over.
    taken = subprocess.run(
        [
            PYTHON,
            "-c",
            "import os, sys; from pathlib import Path\n"
            "from daq.campaign.manifest import folder_lock\n"
            "with folder_lock(Path(sys.argv[1])): print(os.getpid())",
            str(folder),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert taken.returncode == 0, taken.stderr
    assert (folder / ".daq.lock").read_text() == taken.stdout


@pytest.mark.parametrize(
    ("signum", "write", "code", "outcomes"),
    [
        (signal.SIGINT, 1, 130, ["interrupted"]),  # as run 1's row is written: not started
        (signal.SIGTERM, 2, 143, ["success"]),  # as run 1's outcome is written
        (signal.SIGHUP, 3, 129, ["success", "interrupted"]),  # as run 2's row is written
    ],
)
def test_a_stop_signal_while_the_manifest_is_written_waits_for_it(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    signum: int,
    write: int,
    code: int,
    outcomes: list[str],
) -> None:
    # In this process: the signal is raised in the middle of a manifest write, which ends
    # before the signal stops the schedule; no row is left running.
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN.replace("realtime = true", "realtime = false"))
    writes: list[int] = []

    def signalled_midway(folder: Path, rows: object) -> None:
        writes.append(1)
        if len(writes) == write:
            signal.raise_signal(signum)
        write_manifest(folder, rows)  # type: ignore[arg-type]

    monkeypatch.setattr("daq.campaign.store.write_manifest", signalled_midway)
    folder = tmp_path / "campaign"
    # Ctrl-C raises here whatever this process inherited: a shell's background job starts
    # with SIGINT ignored, and Python then leaves it ignored.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(InterruptedByUserError, match="--resume") as caught:
            run_schedule(load_schedule(str(plan)), folder)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert caught.value.exit_code == code
    rows = read_manifest(folder)
    assert [row.outcome for row in rows] == outcomes
    assert all(row.ended_utc is not None for row in rows)
