"""Campaigns a lab can rely on: the manifest, ``--resume`` after an interruption or a crash,
``--retry-aborted``, repeats, the rest between trials, and the closing table."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import daq
from daq.campaign.manifest import ManifestRow, read_manifest, sha256_of
from daq.campaign.schedule import (
    Schedule,
    ScheduleRun,
    load_schedule,
    run_schedule,
    wait_for_rest_pose,
)
from daq.core.clock import VirtualClock
from daq.core.errors import ConfigError, InterruptedByUserError, ScheduleStoppedError
from daq.core.samples import Measurement, Outcome, Subscriber, TickSample, Vector
from daq.drivers.link import LinkDriver
from daq.emulator.firmware import LimbFirmware
from daq.emulator.memory import MemoryTransport
from tests.support import CliResult, assert_one_clear_line

Cli = Callable[..., CliResult]

PLAN = """\
[defaults]
controller = "svd-pi"
duration_s = 2
reference = "step"
step_on_s = 0.5
step_off_s = 1.5

[[trial]]
label = "a"
kp = 1.0

[[trial]]
label = "b"

[[trial]]
label = "c"
kp = 0.5
"""

INTERRUPT_TICK = 120
"""The tick (of 200) at which the trial under test is interrupted."""


class InterruptAt:
    """A subscriber that presses Ctrl-C (raises KeyboardInterrupt) at a given tick, or ends
    the process there (``SystemExit``, as a crash would leave things)."""

    def __init__(self, tick: int, error: type[BaseException] = KeyboardInterrupt) -> None:
        self.tick, self.error = tick, error

    def start(self, info: dict[str, Any]) -> None:
        pass

    def sample(self, sample: TickSample) -> None:
        if sample.tick == self.tick:
            raise self.error

    def event(self, time_s: float, kind: str, message: str) -> None:
        pass

    def stop(self, outcome: Outcome) -> None:
        pass


def on_trial_number(number: int, subscriber: Subscriber) -> Callable[[], Sequence[Subscriber]]:
    """Subscribers for each trial run: ``subscriber`` for the ``number``-th one only."""
    calls = [0]

    def make() -> Sequence[Subscriber]:
        calls[0] += 1
        return [subscriber] if calls[0] == number else []

    return make


def plan_file(tmp_path: Path, text: str = PLAN) -> Schedule:
    path = tmp_path / "plan.toml"
    path.write_text(text)
    return load_schedule(str(path))


def labels_run(done: ScheduleRun) -> list[str]:
    """The labels of the trials a call of run_schedule ran, from their recordings."""
    return [daq.load(report.result.path).attrs["trial"]["spec"]["label"] for report in done.reports]


def rows_of(folder: Path) -> list[ManifestRow]:
    return read_manifest(folder)


def test_the_manifest_says_what_ran_and_pandas_reads_it(tmp_path: Path) -> None:
    folder = tmp_path / "campaign"
    done = run_schedule(plan_file(tmp_path), folder)
    frame = pd.read_json(folder / "manifest.jsonl", lines=True)
    assert list(frame["label"]) == ["a", "b", "c"]
    assert list(frame["run"]) == [1, 2, 3]
    assert set(frame["outcome"]) == {"success"}
    for row, recording in zip(rows_of(folder), done.recordings, strict=True):
        assert folder / row.file == recording
        assert row.sha256 == sha256_of(recording)
        assert row.settings["label"] == row.label
        assert daq.load(recording).attrs["trial"]["spec"] == row.settings
        assert row.ended_utc is not None and row.started_utc < row.ended_utc
    assert not list(folder.glob(".manifest-*"))  # no temporary file left behind


def test_a_campaign_interrupted_mid_trial_resumes_running_each_trial_once(
    tmp_path: Path,
) -> None:
    plan, folder = plan_file(tmp_path), tmp_path / "campaign"
    with pytest.raises(InterruptedByUserError, match=r"run 2 of 3 interrupted.*--resume"):
        run_schedule(plan, folder, subscribers=on_trial_number(2, InterruptAt(INTERRUPT_TICK)))
    before = rows_of(folder)
    assert [(row.label, row.outcome) for row in before] == [("a", "success"), ("b", "interrupted")]
    partial = folder / before[1].file
    assert daq.load(partial).attrs["trial"]["spec"]["label"] == "b"
    assert len(daq.load(partial)) == INTERRUPT_TICK + 1  # it really stopped mid-trial
    first_file = (folder / before[0].file).read_bytes()

    resumed = run_schedule(plan, folder, resume=True)

    assert labels_run(resumed) == ["b", "c"]  # a not rerun
    rows = rows_of(folder)
    assert [(row.run, row.label, row.outcome) for row in rows] == [
        (1, "a", "success"),
        (2, "b", "interrupted"),
        (2, "b", "success"),
        (3, "c", "success"),
    ]
    assert rows[0] == before[0]  # the finished trial's row, untouched
    assert (folder / rows[0].file).read_bytes() == first_file
    # The partial recording is kept, aside and out of the campaign's reports.
    aside = rows[1].set_aside
    assert aside is not None and aside.startswith("set-aside/") and aside.endswith(".partial")
    assert sha256_of(folder / aside) == rows[1].sha256
    assert not (folder / rows[1].file).exists() or rows[1].file == rows[2].file
    assert sorted(p.name for p in folder.rglob("*.mcap")) == sorted(
        Path(row.file).name for row in rows if row.outcome == "success"
    )
    assert [p.name for p in resumed.recordings] == [Path(rows[i].file).name for i in (0, 2, 3)]
    for row in rows:
        if row.outcome == "success":
            assert sha256_of(folder / row.file) == row.sha256


def test_a_crash_mid_trial_is_resumed_too(tmp_path: Path) -> None:
    plan, folder = plan_file(tmp_path), tmp_path / "campaign"
    with pytest.raises(SystemExit):  # the process "dies" mid-trial: its row says running
        run_schedule(plan, folder, subscribers=on_trial_number(1, InterruptAt(50, SystemExit)))
    assert [row.outcome for row in rows_of(folder)] == ["running"]
    run_schedule(plan, folder, resume=True)
    rows = rows_of(folder)
    assert [(row.label, row.outcome) for row in rows] == [
        ("a", "crashed"),
        ("a", "success"),
        ("b", "success"),
        ("c", "success"),
    ]
    assert rows[0].set_aside is not None and (folder / rows[0].set_aside).exists()


def test_ctrl_c_between_trials_stops_cleanly_and_resumes(tmp_path: Path) -> None:
    plan, folder = plan_file(tmp_path), tmp_path / "campaign"

    def pressed(seconds: float) -> None:
        raise KeyboardInterrupt

    with pytest.raises(InterruptedByUserError, match=r"between trials.*--resume") as stopped:
        run_schedule(plan, folder, rest_s=1.0, sleep=pressed)
    assert stopped.value.exit_code == 130
    assert [(row.label, row.outcome) for row in rows_of(folder)] == [("a", "success")]
    run_schedule(plan, folder, resume=True)
    assert [row.label for row in rows_of(folder)] == ["a", "b", "c"]


def test_a_changed_plan_is_refused_not_mixed(tmp_path: Path) -> None:
    plan, folder = plan_file(tmp_path), tmp_path / "campaign"
    with pytest.raises(InterruptedByUserError):
        run_schedule(plan, folder, subscribers=on_trial_number(2, InterruptAt(10)))
    changed = plan_file(tmp_path, PLAN.replace("kp = 1.0", "kp = 1.5"))
    with pytest.raises(ConfigError, match=r"plan changed .* run 1 \(a\) kp was 1.0, now 1.5"):
        run_schedule(changed, folder, resume=True)
    fewer = plan_file(tmp_path, PLAN.split('[[trial]]\nlabel = "b"')[0])
    with pytest.raises(ConfigError, match="its manifest has run 2"):
        run_schedule(fewer, folder, resume=True)
    assert len(rows_of(folder)) == 2  # nothing was touched


def test_a_folder_with_a_campaign_needs_resume_and_resume_needs_one(tmp_path: Path) -> None:
    plan, folder = plan_file(tmp_path), tmp_path / "campaign"
    with pytest.raises(ConfigError, match="holds no campaign to resume"):
        run_schedule(plan, folder, resume=True)
    run_schedule(plan, folder)
    with pytest.raises(ConfigError, match=r"already holds a campaign.*--resume"):
        run_schedule(plan, folder)
    again = run_schedule(plan, folder, resume=True)  # all done: nothing runs
    assert again.reports == [] and len(again.recordings) == 3


ABORTING = PLAN.replace("kp = 1.0", "kp = 1.0\nsafety = { angle_limit_deg = 5.0 }")
"""Trial a aborts: its angle limit is below the step target."""


def test_an_aborted_trial_is_run_again_only_with_retry_aborted(tmp_path: Path) -> None:
    plan, folder = plan_file(tmp_path, ABORTING), tmp_path / "campaign"
    with pytest.raises(ScheduleStoppedError, match=r"stopped after trial 1 of 3.*--resume"):
        run_schedule(plan, folder)
    resumed = run_schedule(plan, folder, resume=True)
    assert labels_run(resumed) == ["b", "c"]
    assert [(row.label, row.outcome) for row in rows_of(folder)] == [
        ("a", "abort"),
        ("b", "success"),
        ("c", "success"),
    ]
    aborted_file = rows_of(folder)[0].file
    with pytest.raises(ScheduleStoppedError, match="stopped after trial 1 of 3"):
        run_schedule(plan, folder, resume=True, retry_aborted=True)  # it aborts again
    rows = rows_of(folder)
    assert [(row.label, row.outcome) for row in rows] == [
        ("a", "abort"),
        ("b", "success"),
        ("c", "success"),
        ("a", "abort"),
    ]
    assert rows[0].set_aside == f"set-aside/{Path(aborted_file).name}.abort"
    assert (folder / rows[0].set_aside).exists()
    assert sha256_of(folder / rows[0].set_aside) == rows[0].sha256


def test_repeats_are_each_their_own_recording_and_row(tmp_path: Path) -> None:
    text = PLAN.split('[[trial]]\nlabel = "b"')[0].replace("kp = 1.0", "kp = 1.0\nrepeat = 3")
    folder = tmp_path / "campaign"
    done = run_schedule(plan_file(tmp_path, text), folder)
    rows = rows_of(folder)
    assert [(row.run, row.label, row.settings["seed"]) for row in rows] == [
        (1, "a-r1", 0),
        (2, "a-r2", 1),
        (3, "a-r3", 2),
    ]
    assert len({row.sha256 for row in rows}) == 3  # different noise, different recordings
    assert [daq.load(path).attrs["trial"]["spec"]["seed"] for path in done.recordings] == [0, 1, 2]


def test_the_closing_table_lists_this_campaign_in_run_order(cli: Cli, tmp_path: Path) -> None:
    folder = tmp_path / "campaign"
    earlier = cli("run", "-t", "step", "-d", "1", "--quiet", "--label", "earlier", "--out", folder)
    assert earlier.code == 0, earlier.err
    path = tmp_path / "plan.toml"
    path.write_text(PLAN.replace('label = "a"', 'label = "zz"'))  # runs first, sorts last
    result = cli("schedule", path, "--out", folder)
    assert result.code == 0, result.err
    table = result.out.split(f"\n{folder}\n", 1)[1]
    shown = [line.split()[0] for line in table.splitlines()[1:] if line.strip(" -")]
    rows = rows_of(folder)
    assert shown == [row.file for row in rows]
    assert [row.label for row in rows] == ["zz", "b", "c"]
    assert "earlier" not in table


def test_resume_without_out_continues_the_newest_campaign(
    cli: Cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "plan.toml").write_text(PLAN)
    plan = load_schedule("plan.toml")
    older, newer = Path("runs/plan-20260101-000000"), Path("runs/plan-20260102-000000")
    run_schedule(plan, older)
    with pytest.raises(InterruptedByUserError):
        run_schedule(plan, newer, subscribers=on_trial_number(3, InterruptAt(10)))
    Path("runs/plan-20270101-000000").mkdir()  # newer, but no campaign in it
    result = cli("schedule", "plan.toml", "--resume")
    assert result.code == 0, result.err
    assert f"resuming {newer}, the newest campaign of plan" in result.err
    assert [row.outcome for row in rows_of(newer)] == [
        "success",
        "success",
        "interrupted",
        "success",
    ]
    assert len(rows_of(older)) == 3
    nothing = cli("schedule", "plan.toml", "--resume", "--out", "runs/none")
    assert nothing.code == 1 and "holds no campaign to resume" in nothing.err


def test_retry_aborted_goes_with_resume(cli: Cli, tmp_path: Path) -> None:
    (tmp_path / "plan.toml").write_text(PLAN)
    result = cli("schedule", tmp_path / "plan.toml", "--retry-aborted", "--out", tmp_path / "x")
    assert result.code == 1 and "--retry-aborted goes with --resume" in result.err
    assert not (tmp_path / "x").exists()


# -- the rest between trials -----------------------------------------------------------


class Watched:
    """A driver that passes everything through and keeps what was sent."""

    def __init__(self, driver: LinkDriver) -> None:
        self.driver, self.name = driver, driver.name
        self.sent: list[Vector] = []
        self.closed = False

    async def connect(self) -> None:
        await self.driver.connect()

    async def read(self) -> Measurement:
        return await self.driver.read()

    async def send(self, command: Vector) -> None:
        self.sent.append(np.array(command))
        await self.driver.send(command)

    async def close(self) -> None:
        self.closed = True
        await self.driver.close()

    def describe(self) -> dict[str, Any]:
        return self.driver.describe()


def bent_limb() -> tuple[LinkDriver, LimbFirmware, VirtualClock]:
    """The emulated limb in memory, bent by 3 s of heating one pair, then left."""
    clock = VirtualClock()
    firmware = LimbFirmware()
    driver = LinkDriver(MemoryTransport(firmware, clock), clock=clock)

    async def heat() -> Measurement:
        await driver.connect()
        start = clock.now()
        for k in range(300):
            await clock.sleep_until(start + k * 0.01)
            await driver.send(np.array([0.8, 0.0]))
        sample = await driver.read()
        await driver.close()
        return sample

    bent = asyncio.run(heat())
    assert min(abs(bent.yaw_deg), abs(bent.pitch_deg)) > 20
    return driver, firmware, clock


def test_the_rest_wait_reads_the_limb_until_it_is_back_near_rest() -> None:
    link, firmware, clock = bent_limb()
    watched = Watched(link)
    start = clock.now()
    rest = asyncio.run(wait_for_rest_pose(watched, clock, 5.0, 60.0))
    assert rest.reached and max(abs(rest.yaw_deg), abs(rest.pitch_deg)) <= 5.0
    assert 1.0 < rest.waited_s < 60.0 and clock.now() - start == pytest.approx(
        rest.waited_s, abs=0.05
    )
    assert watched.sent and all(not command.any() for command in watched.sent)  # coils off
    assert watched.closed and not firmware.applied.any()


def test_the_rest_wait_gives_up_after_its_timeout() -> None:
    link, _, clock = bent_limb()
    watched = Watched(link)
    rest = asyncio.run(wait_for_rest_pose(watched, clock, 0.001, 2.0))
    assert not rest.reached and rest.waited_s == pytest.approx(2.0, abs=0.11)
    assert max(abs(rest.yaw_deg), abs(rest.pitch_deg)) > 0.001
    assert watched.closed and all(not command.any() for command in watched.sent)


def test_the_simulated_limb_rests_at_no_cost(tmp_path: Path) -> None:
    plan = plan_file(tmp_path, PLAN.replace("[defaults]", "[defaults]\nrest_until_within_deg = 2"))
    slept: list[float] = []

    def no_limb(spec: Any) -> Any:
        raise AssertionError("the simulated limb needs no rest-pose wait")

    run_schedule(plan, tmp_path / "campaign", sleep=slept.append, open_limb=no_limb)
    assert slept == []


def test_a_real_limb_waits_for_its_rest_pose(tmp_path: Path) -> None:
    # The schedule's own rest-pose path, with the limb reached through the in-memory link.
    from daq.campaign.rest import wait_for_rest_pose_of as _wait_for_rest_pose

    opened: list[Watched] = []
    link, _, clock = bent_limb()

    def open_limb(spec: Any) -> tuple[Watched, VirtualClock]:
        opened.append(Watched(link))
        return opened[-1], clock

    plan = plan_file(
        tmp_path,
        PLAN.replace("[defaults]", '[defaults]\ndriver = "serial"\nport = "/dev/null"').replace(
            'label = "b"', 'label = "b"\nrest_until_within_deg = 5'
        ),
    )
    _wait_for_rest_pose(plan.runs[1], open_limb)
    assert len(opened) == 1 and opened[0].closed
    assert opened[0].sent and all(not command.any() for command in opened[0].sent)


def test_a_simulated_limb_on_the_wall_clock_rests_only_when_asked(tmp_path: Path) -> None:
    # It starts every trial as a fresh, cold limb at rest: no cooling time, no pose wait.
    realtime = PLAN.replace(
        "[defaults]", "[defaults]\nrealtime = true\nrest_until_within_deg = 5"
    ).replace("duration_s = 2", "duration_s = 0.2")
    plan = plan_file(tmp_path, realtime)
    plan = Schedule(plan.name, plan.source, plan.runs[:2], plan.given)

    def no_limb(spec: Any) -> Any:
        raise AssertionError("the simulated limb needs no rest-pose wait")

    for rest_s, expected in ((None, []), (0.5, [0.5])):
        slept: list[float] = []
        folder = tmp_path / f"campaign-{len(expected)}"
        run_schedule(plan, folder, sleep=slept.append, open_limb=no_limb, rest_s=rest_s)
        assert slept == expected  # --rest, when given, is honoured
        assert [row.outcome for row in read_manifest(folder)] == ["success"] * 2


def test_jobs_is_refused_for_trials_on_the_wall_clock(cli: Cli, tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text(PLAN.replace('label = "b"', 'label = "b"\nrealtime = true'))
    assert_one_clear_line(
        cli("schedule", path, "--jobs", "2", "--out", tmp_path / "x"),
        "--jobs runs simulated trials side by side; run 2 (b) runs on the wall clock",
        "--jobs 1",
    )
    assert not (tmp_path / "x").exists()
    assert_one_clear_line(
        cli("schedule", path, "--jobs", "0", "--out", tmp_path / "x"), "--jobs must be"
    )


def test_jobs_left_to_choose_are_one_per_cpu_for_simulated_trials_only(tmp_path: Path) -> None:
    import os

    from daq.campaign.schedule import auto_jobs

    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    path = tmp_path / "plan.toml"
    path.write_text('[defaults]\nduration_s = 1\n[[trial]]\nlabel = "a"\nrepeat = 40\n')
    runs = list(enumerate(load_schedule(str(path)).runs, start=1))
    assert auto_jobs(runs) == min(cpus or 1, 40)
    assert auto_jobs(runs[:1]) == 1  # one trial: no pool
    assert auto_jobs(runs, rest_s=5.0) == 1  # rests between trials: one after another
    path.write_text(
        '[defaults]\nduration_s = 1\n[[trial]]\nlabel = "a"\n'
        '[[trial]]\nlabel = "b"\nrealtime = true\n'
    )
    assert auto_jobs(list(enumerate(load_schedule(str(path)).runs, start=1))) == 1
