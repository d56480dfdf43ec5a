"""A campaign that can be trusted when things go wrong: errors that cross a process boundary,
a manifest that cannot be written, a folder two processes want, a stop that comes just as a
trial ends, and schedules refused before anything runs."""

from __future__ import annotations

import errno
import inspect
import os
import pickle
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

import daq.core.errors
import daq.trial.runner
from daq.campaign.manifest import LOCK_NAME, folder_lock, read_manifest, write_manifest
from daq.campaign.schedule import load_schedule, run_schedule
from daq.core.errors import (
    DaqError,
    FolderInUseError,
    InterruptedByUserError,
    OutputError,
)
from tests.support import CliResult, assert_one_clear_line

Cli = Callable[..., CliResult]

PLAN = """\
[defaults]
controller = "svd-pi"
reference = "step"
step_on_s = 0.5
step_off_s = 1.5
duration_s = 2

[[trial]]
label = "a"

[[trial]]
label = "b"
"""


def plan_at(tmp_path: Path, text: str = PLAN) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text(text)
    return path


# -- errors across a process boundary -------------------------------------------------------


def every_error() -> Iterator[type[DaqError]]:
    """DaqError and every class below it, found by walking the tree."""
    found = [DaqError]
    while found:
        error = found.pop()
        yield error
        found += error.__subclasses__()


def an_instance(error: type[DaqError]) -> DaqError:
    """The class built with a made-up value for each argument its constructor asks for."""
    if error.__init__ is Exception.__init__:  # no constructor of its own
        return error("the message")
    arguments = {
        name: f"{name}-value"
        for name, parameter in inspect.signature(error.__init__).parameters.items()
        if name != "self"
        if parameter.default is inspect.Parameter.empty
        and parameter.kind not in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD)
    }
    return error(**arguments)


def test_the_walk_finds_every_error_class_of_the_module() -> None:
    defined = {
        value
        for value in vars(daq.core.errors).values()
        if inspect.isclass(value) and issubclass(value, DaqError)
    }
    assert set(every_error()) == defined


@pytest.mark.parametrize("error", list(every_error()), ids=lambda error: error.__name__)
def test_every_error_survives_a_process_boundary(error: type[DaqError]) -> None:
    original = an_instance(error)
    copied = pickle.loads(pickle.dumps(original))
    assert type(copied) is error
    assert str(copied) == str(original) and copied.args == original.args
    assert vars(copied) == vars(original)  # path, problem, line, by…
    assert copied.exit_code == original.exit_code


def test_a_recording_error_keeps_its_path_and_problem_across() -> None:
    copied = pickle.loads(
        pickle.dumps(daq.core.errors.RecordingError("x.mcap", "is not ours", line=3))
    )
    assert (copied.path, copied.problem, copied.line) == (Path("x.mcap"), "is not ours", 3)
    assert str(copied) == "x.mcap:3: is not ours"


@pytest.mark.parametrize(("by", "code"), [("Ctrl-C", 130), ("SIGTERM", 143), ("SIGHUP", 129)])
def test_a_stop_exits_with_128_plus_its_signal(by: str, code: int) -> None:
    assert InterruptedByUserError(by, "x").exit_code == code
    assert pickle.loads(pickle.dumps(InterruptedByUserError(by, "x"))).exit_code == code


# -- the manifest when the disk says no -----------------------------------------------------


def test_a_manifest_that_cannot_be_written_is_one_error_and_the_old_one_stays(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "campaign"
    run_schedule(load_schedule(str(plan_at(tmp_path))), folder)
    before = (folder / "manifest.jsonl").read_bytes()

    def too_large(descriptor: int) -> None:
        raise OSError(errno.EFBIG, os.strerror(errno.EFBIG))

    monkeypatch.setattr(os, "fsync", too_large)
    with pytest.raises(OutputError, match=r"manifest\.jsonl cannot be written: File too large"):
        write_manifest(folder, read_manifest(folder)[:1])
    assert (folder / "manifest.jsonl").read_bytes() == before
    assert not [path for path in folder.iterdir() if path.suffix == ".tmp"]  # none left over


def test_the_manifest_is_readable_as_the_umask_allows_like_the_recordings(
    tmp_path: Path,
) -> None:
    umask = os.umask(0o022)
    try:
        folder = tmp_path / "campaign"
        run_schedule(load_schedule(str(plan_at(tmp_path))), folder)
    finally:
        os.umask(umask)
    recording = next(folder.glob("*.mcap"))
    assert (folder / "manifest.jsonl").stat().st_mode & 0o777 == 0o644
    assert recording.stat().st_mode & 0o777 == 0o644


def test_a_run_whose_row_cannot_be_written_is_not_left_in_the_manifest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "campaign"
    real = write_manifest
    writes: list[int] = []

    def second_start_fails(where: Path, rows: Any) -> None:
        writes.append(len(rows))
        if len(writes) == 3:  # run 1 started and finished; run 2's start is refused
            raise OutputError("disk full")
        real(where, rows)

    monkeypatch.setattr("daq.campaign.store.write_manifest", second_start_fails)
    with pytest.raises(OutputError, match="disk full"):
        run_schedule(load_schedule(str(plan_at(tmp_path))), folder)
    assert [(row.label, row.outcome) for row in read_manifest(folder)] == [("a", "success")]


# -- one process per campaign folder --------------------------------------------------------


def test_a_folder_is_locked_for_the_run_and_a_second_process_is_told_whose_it_is(
    tmp_path: Path,
) -> None:
    folder = tmp_path / "campaign"
    with folder_lock(folder):
        assert (folder / LOCK_NAME).read_text() == f"{os.getpid()}\n"
        second = folder_lock(folder)
        with pytest.raises(FolderInUseError, match=rf"daq process {os.getpid()} is running"):
            second.__enter__()
        with pytest.raises(FolderInUseError, match=str(os.getpid())):
            run_schedule(load_schedule(str(plan_at(tmp_path))), folder)
        assert not (folder / "manifest.jsonl").exists()
    with folder_lock(folder):  # let go: free again
        pass


def test_a_lock_file_left_by_a_dead_process_is_taken_over(tmp_path: Path) -> None:
    folder = tmp_path / "campaign"
    folder.mkdir()
    (folder / LOCK_NAME).write_text("999999999\n")  # its holder is gone: no flock on it
    run_schedule(load_schedule(str(plan_at(tmp_path))), folder)
    assert [row.outcome for row in read_manifest(folder)] == ["success", "success"]
    assert (folder / LOCK_NAME).read_text() == f"{os.getpid()}\n"


def test_a_schedule_refused_leaves_no_folder_behind(cli: Cli, tmp_path: Path) -> None:
    plan = plan_at(tmp_path, PLAN.replace('label = "b"', 'label = "b"\nrealtime = true'))
    assert_one_clear_line(cli("schedule", plan, "--jobs", "2", "--out", tmp_path / "x"), "--jobs")
    assert not (tmp_path / "x").exists()


# -- a stop just as a trial ends ------------------------------------------------------------


def test_a_ctrl_c_between_a_trial_and_its_row_leaves_no_running_row(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = daq.trial.runner.summarise

    def pressed_as_it_ends(*args: Any, **kwargs: Any) -> Any:
        monkeypatch.setattr(daq.trial.runner, "summarise", real)
        raise KeyboardInterrupt  # the trial has ended; its row is not written yet

    monkeypatch.setattr(daq.trial.runner, "summarise", pressed_as_it_ends)
    folder = tmp_path / "campaign"
    plan = load_schedule(str(plan_at(tmp_path)))
    with pytest.raises(InterruptedByUserError, match="--resume") as caught:
        run_schedule(plan, folder)
    assert caught.value.exit_code == 130
    rows = read_manifest(folder)
    assert [(row.label, row.outcome) for row in rows] == [("a", "interrupted")]
    assert rows[0].sha256 is not None and rows[0].ended_utc is not None

    run_schedule(plan, folder, resume=True)
    assert [(row.label, row.outcome) for row in read_manifest(folder)] == [
        ("a", "interrupted"),
        ("a", "success"),
        ("b", "success"),
    ]


# -- refused before anything runs -----------------------------------------------------------


def test_duplicate_labels_are_refused_naming_both_places(cli: Cli, tmp_path: Path) -> None:
    plan = plan_at(tmp_path, PLAN.replace('label = "b"', 'label = "a"'))
    assert_one_clear_line(
        cli("schedule", plan, "--out", tmp_path / "x"),
        "label 'a' is given twice, by trial 1 (line 9) and trial 2 (line 12)",
    )
    assert not (tmp_path / "x").exists()


def test_a_label_repeat_makes_that_another_trial_has_is_refused(cli: Cli, tmp_path: Path) -> None:
    plan = plan_at(
        tmp_path,
        PLAN.replace('label = "a"', 'label = "b-r2"').replace(
            'label = "b"', 'label = "b"\nrepeat = 2'
        ),
    )
    assert_one_clear_line(
        cli("schedule", plan, "--dry-run"),
        "label 'b-r2' is given twice, by trial 1 (line 9) and trial 2 (line 12), repetition 2",
    )


def test_a_replay_without_a_recording_is_one_clear_line(cli: Cli, tmp_path: Path) -> None:
    plan = plan_at(tmp_path, '[[trial]]\nlabel = "a"\ndriver = "replay"\n')
    assert_one_clear_line(
        cli("schedule", plan, "--out", tmp_path / "x"),
        "trial 1 (a)",
        "driver 'replay' needs the recording to replay",
    )


def test_a_duration_past_any_tick_count_is_one_clear_line(cli: Cli, tmp_path: Path) -> None:
    plan = plan_at(tmp_path, '[[trial]]\nlabel = "a"\nduration_s = 1e308\n')
    assert_one_clear_line(
        cli("schedule", plan, "--dry-run"), "trial 1 (a)", "duration_s 1e+308 s at 100 Hz"
    )


@pytest.mark.parametrize(
    ("where", "words"),
    [("/proc/camp", "cannot make the folder"), ("a-file/camp", "a-file is a file, not a folder")],
)
def test_an_output_folder_that_cannot_be_made_is_one_clear_line(
    cli: Cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, where: str, words: str
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a-file").write_text("not a folder")
    assert_one_clear_line(cli("schedule", plan_at(tmp_path), "--out", where), where, words)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_a_read_only_output_folder_is_one_clear_line(cli: Cli, tmp_path: Path) -> None:
    folder = tmp_path / "read-only"
    folder.mkdir(mode=0o555)
    assert_one_clear_line(
        cli("schedule", plan_at(tmp_path), "--out", folder), str(folder), "cannot be written"
    )
