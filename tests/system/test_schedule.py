"""``daq schedule`` as a process: Ctrl-C mid-trial then ``--resume``, and the rest-pose wait
on the emulated limb over a real pseudo-terminal."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import daq
from daq.emulator.firmware import LimbFirmware
from daq.emulator.pty import PtyEmulator
from daq.manifest import read_manifest, sha256_of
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


def test_ctrl_c_mid_trial_then_resume_runs_every_trial_once(tmp_path: Path) -> None:
    plan, folder = tmp_path / "plan.toml", tmp_path / "campaign"
    plan.write_text(PLAN)
    command = [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder)]
    proc = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    deadline = time.monotonic() + 60
    while not any(
        row["label"] == "slow" and (folder / str(row["file"])).exists()
        for row in manifest_rows(folder)
    ):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    time.sleep(1.5)  # well inside the 8 s trial
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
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


@pytest.mark.parametrize("by", ["ctrl-c", "sigterm"])
def test_an_interrupt_with_jobs_ends_every_running_trial_cleanly(tmp_path: Path, by: str) -> None:
    plan, folder = tmp_path / "plan.toml", tmp_path / "campaign"
    plan.write_text(LONG_PLAN)
    proc = subprocess.Popen(
        [PYTHON, "-m", "daq", "schedule", str(plan), "--out", str(folder), "--jobs", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    deadline = time.monotonic() + 120
    while not (
        len(rows := manifest_rows(folder)) == 2
        and all((folder / str(row["file"])).exists() for row in rows)
    ):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    time.sleep(2.0)
    if by == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: to the workers too
    else:
        proc.send_signal(signal.SIGTERM)  # as kill does: to the schedule's process alone
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == (130 if by == "ctrl-c" else 143), err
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
