"""One engine: a plan runs the same trials whichever front end runs it.

A list plan (a schedule) and a grid plan (a sweep) each go through ``daq schedule`` and
``daq sweep``; both front ends expand them to the same checked trials, run them through the
same engine, and record the same samples.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import daq
from daq.analysis.metrics import summary
from daq.campaign.manifest import read_manifest
from daq.campaign.schedule import load_schedule
from daq.campaign.sweep import load_plan, load_sweep
from daq.core.errors import ConfigError
from daq.recording.memory import MemoryRecording
from daq.trial.spec import TrialSpec, run_trial
from tests.support import CliResult, assert_one_clear_line

LIST_PLAN = """
[defaults]
controller = "svd-pi"
reference = "step"
step_on_s = 0.2
step_off_s = 1.2
duration_s = 1.5

[[trial]]
label = "soft"
kp = 0.5

[[trial]]
label = "firm"
kp = 2.0
ki = 3.0
repeat = 2
"""

GRID_PLAN = """
[trial]
controller = "svd-pi"
reference = "figure8"
duration_s = 1.5
[grid]
kp = [0.5, 2.0]
[random]
samples = 2
seed = { integers = [0, 1000] }
[stability]
beta = "off"
"""

COLUMNS = ["time_s", "yaw_deg", "pitch_deg", "u1", "u2", "saturated"]


def both_front_ends(
    cli: Callable[..., CliResult], tmp_path: Path, text: str
) -> tuple[list[Path], pd.DataFrame]:
    """The plan run by ``daq schedule`` and by ``daq sweep``: the campaign's recordings in
    run order, and the sweep's table (its recordings kept)."""
    plan = tmp_path / "plan.toml"
    plan.write_text(text)
    campaign, table = tmp_path / "campaign", tmp_path / "table"
    scheduled = cli("schedule", plan, "--out", campaign, "--jobs", "1")
    assert scheduled.code == 0, scheduled.err
    swept = cli("sweep", plan, "--out", table, "--jobs", "1", "--keep-recordings", "-q")
    assert swept.code == 0, swept.err
    recordings = [campaign / row.file for row in read_manifest(campaign)]
    return recordings, load_sweep(table)


@pytest.mark.parametrize(("text", "trials"), [(LIST_PLAN, 3), (GRID_PLAN, 4)], ids=["list", "grid"])
def test_the_same_plan_through_both_front_ends_runs_the_same_trials(
    cli: Callable[..., CliResult], tmp_path: Path, text: str, trials: int
) -> None:
    recordings, table = both_front_ends(cli, tmp_path, text)
    assert len(recordings) == len(table) == trials
    assert list(table["point"]) == list(range(trials))
    seeds = set()
    for scheduled, row in zip(recordings, table.itertuples(), strict=True):
        ran, swept = daq.load(scheduled), daq.load(str(row.recording))
        assert ran.attrs["trial"]["spec"] == swept.attrs["trial"]["spec"]
        seeds.add(ran.attrs["trial"]["spec"]["seed"])
        for column in COLUMNS:  # bit for bit: the same trial, however it was run
            assert np.array_equal(ran[column].to_numpy(), swept[column].to_numpy()), column
        metrics = summary(ran)
        for key in ("yaw_error_deg", "pitch_error_deg", "saturation_share", "samples"):
            assert getattr(row, key) == metrics[key], key
        assert row.outcome == metrics["exit_status"] == "success"
    assert len(seeds) > 1  # the repeats and the random draws ran with their own seeds


def test_both_front_ends_expand_a_plan_to_the_same_checked_trials(tmp_path: Path) -> None:
    for name, text in (("list", LIST_PLAN), ("grid", GRID_PLAN)):
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        swept = load_plan(str(path)).trials
        assert swept is not None
        scheduled = load_schedule(str(path)).runs
        assert [t.spec for t in scheduled] == [t.spec for t in swept]
        assert [t.point.point_id for t in scheduled] == [t.point.point_id for t in swept]
    runs = load_schedule(str(tmp_path / "list.toml")).runs
    assert [(r.spec.label, r.spec.seed, r.repetition) for r in runs] == [
        ("soft", 0, None),
        ("firm-r1", 0, 1),
        ("firm-r2", 1, 2),
    ]


def test_a_list_plan_as_a_sweep_has_its_runs_as_axes(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    _, table = both_front_ends(cli, tmp_path, LIST_PLAN)
    assert list(table["run"]) == [1, 2, 3]
    assert table["repetition"].isna().tolist() == [True, False, False]
    assert table["repetition"].tolist()[1:] == [1, 2]
    assert table.attrs["sweep"]["axes"] == ["run", "repetition"]


def test_a_sweep_of_a_schedule_still_never_runs_on_a_real_limb(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(LIST_PLAN + '\n[[trial]]\ndriver = "serial"\nport = "/dev/null"\n')
    result = cli("sweep", plan, "--out", tmp_path / "out", "--jobs", "1")
    assert_one_clear_line(result, "never runs on a real limb")
    assert not (tmp_path / "out").exists()


def test_a_schedule_of_a_grid_refuses_plant_axes_in_one_line(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(
        GRID_PLAN.replace("kp = [0.5, 2.0]", '"plant.actuators.heating_time_s" = [1.0]')
    )
    with pytest.raises(ConfigError, match=r"plant\.\* axes are for daq sweep"):
        load_schedule(str(plan))
    result = cli("schedule", plan, "--out", tmp_path / "out")
    assert_one_clear_line(result, "plant.* axes are for daq sweep")


def test_the_one_in_memory_subscriber_gives_the_recording_s_frame(tmp_path: Path) -> None:
    memory = MemoryRecording()
    spec = TrialSpec(controller="svd-pi", reference="figure8", duration_s=1.0)
    result = run_trial(spec, tmp_path / "t.mcap", subscribers=[memory])
    recorded, kept = daq.load(result.path), memory.frame()
    for column in kept.columns:
        assert np.array_equal(kept[column].to_numpy(), recorded[column].to_numpy()), column
        assert kept[column].dtype == recorded[column].dtype, column
    assert kept.attrs["trial"]["spec"] == recorded.attrs["trial"]["spec"]
    assert memory.outcomes[-1].exit_status == "success" and len(memory.times) == len(kept)
