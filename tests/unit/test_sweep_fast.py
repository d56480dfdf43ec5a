"""Sweeps at kernel speed: a point that keeps no recording is scored from the kernel's
arrays, and a worker's batch of points shares what they have in common; neither changes a
row. The references are the recording's own row (``--keep-recordings``) and the timing
loop's (``engine="loop"``)."""

from __future__ import annotations

import math
import pickle
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

import daq
from daq.analysis.metrics import summary
from daq.campaign import jobs
from daq.campaign import sweep as sweep_module
from daq.campaign.sweep import InlineExecutor, load_sweep, parse_plan, run_sweep
from daq.trial import engine
from daq.trial.spec import TrialSpec, run_trial

# Every kind of row: trajectory and step metrics, the PI family and open loop, a thermal
# budget that cuts commands, a trial the angle limit stops, a limb with a plant.* value
# and plausible limbs, noise seeds.
PLANS = {
    "trajectory": """
[trial]
reference = "figure8"
duration_s = 2
[grid]
controller = ["svd-hanus", "svd-pi", "open-loop"]
kp = [0.5, 2.0]
[random]
samples = 2
seed = { integers = [0, 1000] }
plant_sample = { integers = [1, 1000] }
[stability]
beta = "off"
""",
    "step": """
[trial]
controller = "svd-pi"
reference = "step"
step_on_s = 0.2
step_off_s = 1.5
duration_s = 2
[grid]
ki = [0.5, 3.0]
"safety.angle_limit_deg" = [1.0, 150.0]
"plant.actuators.heating_time_s" = [0.5, 1.0]
[stability]
beta = "off"
""",
    "budget": """
[trial]
controller = "svd-hanus"
reference = "circle"
duration_s = 3
safety = { thermal_window_s = 1.0, thermal_max_mean_duty = 0.05 }
[grid]
kp = [1.0, 4.0]
[stability]
beta = "off"
""",
}

TIMING = ["trial_wall_s", "task_wall_s", "worker"]


def plan_of(name: str) -> sweep_module.SweepPlan:
    return parse_plan(PLANS[name], name, f"{name}.toml")


def rows(folder: Path) -> pd.DataFrame:
    return load_sweep(folder).drop(columns=[*TIMING, "recording"], errors="ignore")


def assert_rows_equal(fast: pd.DataFrame, reference: pd.DataFrame, tolerance: float) -> None:
    assert list(fast.columns) == list(reference.columns)
    assert len(fast) == len(reference) > 0
    for name in fast.columns:
        for got, want in zip(fast[name], reference[name], strict=True):
            if isinstance(want, float) and not isinstance(want, bool):
                assert math.isclose(got, want, rel_tol=0, abs_tol=tolerance) or (
                    math.isnan(got) and math.isnan(want)
                ), name
            else:
                assert got == want, name


@pytest.mark.parametrize("name", sorted(PLANS))
def test_a_point_without_a_recording_has_the_row_of_the_recorded_one(
    name: str, tmp_path: Path
) -> None:
    plan = plan_of(name)
    run_sweep(plan, tmp_path / "fast", InlineExecutor())
    run_sweep(plan, tmp_path / "kept", InlineExecutor(), keep_recordings=True)
    fast, kept = rows(tmp_path / "fast"), rows(tmp_path / "kept")
    assert_rows_equal(fast, kept, 0.0)  # the same arrays: equal, not close
    assert set(fast["outcome"]) >= {"success"}
    # ... and the recording kept is what the row says, read back from the file.
    recordings = sorted((tmp_path / "kept" / "recordings").iterdir())
    for path, (_, row) in zip(recordings, fast.iterrows(), strict=True):
        read = summary(daq.load(path))
        for key in ("yaw_error_deg", "pitch_error_deg", "saturation_share", "u1_duty"):
            assert row[key] == read[key] or (math.isnan(row[key]) and math.isnan(read[key]))
        assert (row["samples"], row["outcome"]) == (read["samples"], read["exit_status"])


def test_the_fast_rows_equal_the_timing_loops(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same points, the loop-run sweep (every trial on the timing loop, recorded):
    the same table to 1e-9."""
    fast: dict[str, pd.DataFrame] = {}
    for name in sorted(PLANS):
        run_sweep(plan_of(name), tmp_path / f"fast-{name}", InlineExecutor())
        fast[name] = rows(tmp_path / f"fast-{name}")
    monkeypatch.setattr(engine, "kernel_blockers", lambda *a, **k: ["the loop, for the test"])
    for name in sorted(PLANS):
        run_sweep(plan_of(name), tmp_path / f"loop-{name}", InlineExecutor())
        assert_rows_equal(fast[name], rows(tmp_path / f"loop-{name}"), 1e-9)


def test_no_recording_is_written_for_a_point_that_keeps_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    paths: list[Path | None] = []
    real = jobs.run_spec

    def watching(spec: TrialSpec, path: Path | None, collector: jobs.Collector) -> Any:
        paths.append(path)
        return real(spec, path, collector)

    monkeypatch.setattr(jobs, "run_spec", watching)
    run_sweep(plan_of("step"), tmp_path / "s", InlineExecutor())
    assert paths == [None] * 8
    assert not list((tmp_path / "s").rglob("*.mcap"))


def test_a_batch_is_sent_compactly_and_rebuilt_as_the_client_checked_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    plan = plan_of("trajectory")
    assert plan.trials is not None
    tasks = [jobs.Task(t.point, t.spec, t.plant, None) for t in plan.trials]
    batch = jobs.PointBatch(tuple(tasks))
    sent = pickle.dumps(batch)
    assert len(sent) < sum(len(pickle.dumps(task)) for task in tasks) / 2
    checks: list[TrialSpec] = []
    real = TrialSpec.make_controller  # a spec's check builds its controller

    def counting(self: TrialSpec) -> Any:
        checks.append(self)
        return real(self)

    monkeypatch.setattr(TrialSpec, "make_controller", counting)
    pickle.loads(pickle.dumps(tasks[0]))
    assert len(checks) == 1  # a spec unpickled alone is checked again
    received = pickle.loads(sent)
    assert len(checks) == 2  # the base spec only: each point is the client's, as checked
    assert [t.spec for t in received.tasks] == [t.spec for t in tasks]
    assert [t.spec.to_dict() for t in received.tasks] == [t.spec.to_dict() for t in tasks]
    assert [t.point for t in received.tasks] == [t.point for t in tasks]


def test_a_batch_gives_the_rows_of_its_points_run_one_by_one() -> None:
    """Within a batch the controller and the limb are built once for the points that share
    them; the rows (and the kept recordings' metadata) are those of each point alone."""
    plan = plan_of("trajectory")
    assert plan.trials is not None
    tasks = [jobs.Task(t.point, t.spec, t.plant, None) for t in plan.trials]
    alone = [jobs.run_point(task) for task in tasks]
    together = jobs.run_batch(pickle.loads(pickle.dumps(jobs.PointBatch(tuple(tasks)))))
    for one, other in zip(alone, together, strict=True):
        for key in set(one) - set(TIMING):
            assert one[key] == other[key] or (one[key] != one[key] and other[key] != other[key])


def test_shared_pieces_leave_each_recording_as_it_would_be_alone(tmp_path: Path) -> None:
    specs = [
        TrialSpec(reference="figure8", duration_s=1.0, kp=kp, seed=seed)
        for kp, seed in ((1.0, 3), (1.0, 3), (2.0, 3), (1.0, 4))
    ]
    alone = []
    for n, spec in enumerate(specs):
        run_trial(spec, tmp_path / f"alone-{n}.mcap")
        alone.append(daq.load(tmp_path / f"alone-{n}.mcap"))
    with engine.shared_pieces():
        for n, spec in enumerate(specs):
            run_trial(spec, tmp_path / f"shared-{n}.mcap")
    for n, frame in enumerate(alone):
        shared = daq.load(tmp_path / f"shared-{n}.mcap")
        pd.testing.assert_frame_equal(shared, frame)
        for part in ("spec", "driver", "controller", "reference", "safety"):
            assert shared.attrs["trial"][part] == frame.attrs["trial"][part], part


def test_points_go_to_workers_in_batches_and_every_row_comes_back(tmp_path: Path) -> None:
    class Workers(InlineExecutor):
        """Inline, but as a pool is seen: out of process, one worker."""

        capacity: int | None = 1
        in_process = False

    plan = plan_of("trajectory")
    executor = Workers()
    summary_ = run_sweep(plan, tmp_path / "s", executor)
    assert summary_.ran == plan.size == 12
    # 8 tasks a worker at least: 12 points in 6 batches of 2.
    assert [len(item.tasks) for item in executor.ran] == [2] * 6
    run_sweep(plan, tmp_path / "one", InlineExecutor())
    assert_rows_equal(rows(tmp_path / "s"), rows(tmp_path / "one"), 0.0)


def test_a_batch_stops_at_a_point_a_signal_interrupted(monkeypatch: pytest.MonkeyPatch) -> None:
    plan = plan_of("trajectory")
    assert plan.trials is not None
    tasks = [jobs.Task(t.point, t.spec, t.plant, None) for t in plan.trials[:4]]
    real = jobs.run_spec
    calls: list[int] = []

    def interrupted(spec: TrialSpec, path: Path | None, collector: jobs.Collector) -> Any:
        calls.append(1)
        if len(calls) == 2:
            return "interrupted", "interrupted by SIGTERM"
        return real(spec, path, collector)

    monkeypatch.setattr(jobs, "run_spec", interrupted)
    got = jobs.run_batch(jobs.PointBatch(tuple(tasks)))
    assert [row["outcome"] for row in got] == ["success", "interrupted"]  # the rest: resumed
