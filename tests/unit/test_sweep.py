"""Sweeps: plans, expansion, the table, resume and interruption (in-process, no cluster).

The cluster tests (a local Dask cluster, an external scheduler, Ctrl-C of a real process)
are in ``test_sweep_cluster.py``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import daq
from daq.campaign import gridplan, jobs
from daq.campaign import sweep as sweep_module
from daq.campaign.manifest import folder_lock
from daq.campaign.sweep import (
    ERROR,
    InlineExecutor,
    Progress,
    SweepStore,
    build_spec,
    expand,
    load_plan,
    load_sweep,
    parse_plan,
    run_sweep,
)
from daq.core.errors import ConfigError, FolderInUseError, InputFileError, InterruptedByUserError
from daq.trial.spec import TrialSpec, run_trial
from tests.support import CliResult, assert_one_clear_line

BASE = """
[trial]
controller = "svd-pi"
reference = "step"
step_on_s = 0.2
step_off_s = 2.5
duration_s = 3
"""

GRID = (
    BASE
    + """
[grid]
kp = [0.5, 2.0]
ki = [0.5, 1.5, 3.0]
[stability]
beta = "off"
"""
)


def plan_of(text: str, name: str = "plan") -> sweep_module.SweepPlan:
    return parse_plan(text, name, f"{name}.toml")


# --- plans and expansion ----------------------------------------------------------------


def test_grid_expands_to_every_combination_in_order() -> None:
    points = expand(plan_of(GRID))
    assert [(p.values["kp"], p.values["ki"]) for p in points] == [
        (0.5, 0.5),
        (0.5, 1.5),
        (0.5, 3.0),
        (2.0, 0.5),
        (2.0, 1.5),
        (2.0, 3.0),
    ]
    assert [p.index for p in points] == list(range(6))
    assert all(p.settings["controller"] == "svd-pi" for p in points)
    assert len({p.point_id for p in points}) == 6


def test_random_draws_cover_every_grid_point_and_repeat_exactly() -> None:
    text = GRID.replace(
        "[stability]",
        """[random]
samples = 4
seed = { integers = [0, 1000] }
amplitude_deg = { uniform = [10.0, 40.0] }
[stability]""",
    )
    plan = plan_of(text)
    points = expand(plan)
    assert plan.size == len(points) == 24
    for draw in range(4):
        in_draw = [p for p in points if p.draw == draw]
        assert len(in_draw) == 6  # every grid point, with the same drawn values
        assert len({(p.values["seed"], p.values["amplitude_deg"]) for p in in_draw}) == 1
    seeds = [p.values["seed"] for p in points if p.values["kp"] == 0.5 and p.values["ki"] == 0.5]
    assert len(set(seeds)) == 4 and all(isinstance(s, int) and 0 <= s < 1000 for s in seeds)
    amplitudes = [p.values["amplitude_deg"] for p in points]
    assert all(isinstance(a, float) and 10.0 <= a <= 40.0 for a in amplitudes)
    again = expand(plan_of(text))
    assert [p.point_id for p in again] == [p.point_id for p in points]
    other = expand(plan_of(text.replace("samples = 4", "samples = 4\ndraw_seed = 7")))
    assert [p.values["seed"] for p in other] != [p.values["seed"] for p in points]


@pytest.mark.parametrize(
    ("axis", "values"),
    [
        ("pi_form", ["standard", "parallel"]),
        ("controller", ["svd-pi", "diag-pi"]),
        ("period_s", [10, 20]),
        ("rate_hz", [50, 100]),
        ("seed", [1, 2]),
        ("discretisation", ["tustin", "zoh"]),
        ("safety.input_limit", [0.5, 1.0]),
        ("plant.actuators.cooling_time_s", [3.0, 6.0]),
    ],
)
def test_trial_settings_safety_limits_and_plant_parameters_are_axes(
    axis: str, values: list[object]
) -> None:
    listed = ", ".join(f'"{v}"' if isinstance(v, str) else str(v) for v in values)
    points = expand(plan_of(f'{BASE}\n[grid]\n"{axis}" = [{listed}]\n'))
    assert [p.values[axis] for p in points] == values
    group, _, name = axis.partition(".")
    for point, value in zip(points, values, strict=True):
        if group == "safety":
            assert point.settings["safety"][name] == value
        elif group == "plant":
            assert point.plant[name] == value
        else:
            assert point.settings[axis] == value


def test_a_grid_axis_of_tables_sets_several_settings_together() -> None:
    text = (
        BASE.replace("duration_s = 3\n", "")
        + "[grid]\nkp = [0.5, 2.0]\n"
        + "speed = [{ period_s = 20, duration_s = 21 }, { period_s = 10, duration_s = 11 }]\n"
    )
    plan = plan_of(text.replace('reference = "step"', 'reference = "paper"'))
    assert plan.axes == ("kp", "period_s", "duration_s")
    points = expand(plan)
    assert [(p.values["kp"], p.settings["period_s"], p.settings["duration_s"]) for p in points] == [
        (0.5, 20, 21),
        (0.5, 10, 11),
        (2.0, 20, 21),
        (2.0, 10, 11),
    ]
    with pytest.raises(InputFileError, match="every table must set the same settings"):
        plan_of(BASE + "[grid]\nspeed = [{ period_s = 20 }, { kp = 1.0 }]\n")
    with pytest.raises(InputFileError, match="unknown axis 'periods'"):
        plan_of(BASE + "[grid]\nspeed = [{ periods = 20 }]\n")


def test_every_trial_spec_field_is_a_valid_axis_name() -> None:
    """Axes are checked against TrialSpec's own fields, so a new field (plant_sample) is an
    axis as soon as it lands."""
    names = sweep_module.trial_fields()
    assert {"kp", "ki", "pi_form", "controller", "period_s", "rate_hz", "seed"} <= set(names)
    for name in names:
        if name in ("safety", "driver_options"):
            continue
        sweep_module._check_axis(name, "plan.toml", "grid")
    with pytest.raises(InputFileError, match="unknown axis 'plant_sampel'"):
        sweep_module._check_axis("plant_sampel", "plan.toml", "grid")


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        (BASE + "[grid]\nkpp = [1]\n", "unknown axis 'kpp'"),
        (BASE + "[grid]\nkp = []\n", "kp must be a non-empty list"),
        (BASE + "[grid]\n[random]\nsamples = 2\nseed = { integers = [0, 9] }\n", "[grid] is empty"),
        (BASE + "[grid]\nkp = [1, 1]\n", "lists a value twice"),
        (BASE + "[grid]\nsafety = [1]\n", "safety is a table"),
        (BASE + '[grid]\n"safety.nope" = [1]\n', "unknown safety limit 'nope'"),
        (BASE + '[grid]\n"plant.bend.gain_deg" = [1]\n', "only single-number parameters"),
        (BASE + '[grid]\n"plant.bend.nope" = [1]\n', "unknown plant parameter"),
        (BASE + "[random]\nseed = { integers = [0, 9] }\n", "needs samples = N"),
        (BASE + "[random]\nsamples = 0\nseed = { integers = [0, 9] }\n", "samples must be"),
        (BASE + "[random]\nsamples = 2\nseed = { normal = [0, 9] }\n", "must be one of"),
        (BASE + "[random]\nsamples = 2\nseed = { integers = [5, 5] }\n", "needs LO < HI"),
        (BASE + "[random]\nsamples = 2\nkp = { log_uniform = [0, 2] }\n", "needs LO > 0"),
        (BASE + "[random]\nsamples = 2\nseed = { integers = [0.5, 9] }\n", "whole numbers"),
        (BASE + "[grids]\nkp = [1]\n", "unknown section [grids]"),
        (BASE + '[stability]\nbeta = "maybe"\n', "beta must be one of"),
        (BASE + "[stability]\ndyn = [0.1, 1.5]\n", "dyn takes three positive numbers"),
        ("[trial]\nkp = \n", "is not valid TOML"),
    ],
)
def test_bad_plans_name_the_problem(text: str, problem: str) -> None:
    with pytest.raises(InputFileError) as caught:
        plan_of(text)
    assert problem in str(caught.value)
    assert str(caught.value).startswith("plan.toml")


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        (BASE + "[grid]\nkp = [0.5, -1.0]\n", "point 1: kp must be a number from 0 to 1000"),
        (BASE + '[grid]\ncontroller = ["svd-pi", "pid"]\n', "point 1: unknown controller"),
        (BASE + "label = 'a b'\n", "label 'a b' may hold only"),
        (BASE + "colour = 'red'\n", "unknown setting 'colour'"),
        (BASE + '[grid]\n"plant.actuators.cooling_time_s" = [1.0, -2.0]\n', "must be positive"),
    ],
)
def test_every_point_is_checked_as_a_schedule_trial_before_anything_runs(
    text: str, problem: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        plan_of(text)
    assert problem in str(caught.value)


@pytest.mark.parametrize(
    "where",
    ['driver = "serial"\ndriver_options = { port = "/dev/null" }\n', "realtime = true\n"],
)
def test_a_sweep_never_runs_on_a_real_limb_or_the_wall_clock(where: str) -> None:
    with pytest.raises(ConfigError, match=r"real limb|virtual clock"):
        plan_of(BASE + where)


def test_a_real_limb_on_an_axis_is_refused_too() -> None:
    with pytest.raises(ConfigError, match="never runs on a real limb; driver 'ble'"):
        plan_of(
            BASE.replace('controller = "svd-pi"', 'controller = "svd-pi"\n')
            + 'driver_options = { name = "limb" }\n[grid]\ndriver = ["ble"]\n'
        )


def test_the_built_in_plan_is_valid() -> None:
    plan = load_plan("robust-vs-measured")
    assert {"kp", "ki", "period_s", "duration_s"} <= set(plan.axes)
    assert plan.size == len(expand(plan)) > 50


def test_a_folder_named_like_a_shipped_plan_does_not_hide_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "robust-vs-measured").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_plan("robust-vs-measured").source == "built-in sweep robust-vs-measured"


# --- running: the table -----------------------------------------------------------------


def test_a_sweep_writes_one_row_per_point_with_the_report_metrics(tmp_path: Path) -> None:
    executor = InlineExecutor()
    summary = run_sweep(plan_of(GRID), tmp_path / "s", executor, batch_rows=4)
    assert (summary.total, summary.ran, summary.skipped, summary.failed) == (6, 6, 0, 0)
    frame = daq.load_sweep(tmp_path / "s")
    assert list(frame["point"]) == list(range(6))
    assert set(frame["outcome"]) == {"success"}
    for column in (
        "kp",
        "ki",
        "yaw_error_deg",
        "pitch_error_deg",
        "saturation_share",
        "metric",
        "overruns",
        "reason",
        "trial_wall_s",
    ):
        assert column in frame.columns, column
    assert set(frame["metric"]) == {"step"}
    # Different gains track differently: the errors come from real trials.
    assert frame["yaw_error_deg"].nunique() == 6
    assert (frame["trial_wall_s"] > 0).all()
    parts = sorted(p.name for p in (tmp_path / "s" / "parts").iterdir())
    assert parts == ["trials-000001.parquet", "trials-000002.parquet"]  # batches of 4, then 2
    manifest = frame.attrs["sweep"]
    assert manifest["points"] == 6 and manifest["runs"][0]["status"] == "finished"
    assert manifest["grid_axes"] == ["kp", "ki"]


@pytest.mark.parametrize(
    "change",
    [
        ("", ""),  # a step
        ('reference = "step"', 'reference = "figure8"'),  # a trajectory
        ("duration_s = 3", "duration_s = 3\nsafety = { angle_limit_deg = 1.0 }"),  # aborted
    ],
)
def test_the_table_matches_daq_report_for_the_same_trial(
    tmp_path: Path, change: tuple[str, str]
) -> None:
    text = BASE.replace(*change) + "[grid]\nkp = [0.5]\n[stability]\nbeta = 'off'\n"
    run_sweep(plan_of(text), tmp_path / "s", InlineExecutor(), keep_recordings=True)
    row = load_sweep(tmp_path / "s").iloc[0]
    recording = Path(row["recording"])
    assert recording.parent == tmp_path / "s" / "recordings" and recording.exists()
    report = daq.analysis.metrics.summary(daq.load(recording))
    # The worker scores from memory; daq report reads the recording: the same numbers.
    for key in ("yaw_error_deg", "pitch_error_deg", "saturation_share", "samples", "metric"):
        assert row[key] == report[key], key
    assert row["overruns"] == report["overruns"] and row["outcome"] == report["exit_status"]
    assert row["ran_s"] == report["duration_s"]
    assert daq.load(recording).attrs["trial"]["spec"]["kp"] == 0.5


def test_recordings_are_not_kept_by_default(tmp_path: Path) -> None:
    run_sweep(plan_of(GRID), tmp_path / "s", InlineExecutor())
    assert not list((tmp_path / "s").rglob("*.mcap"))
    assert "recording" not in load_sweep(tmp_path / "s").columns


def test_beta_is_computed_once_per_controller_and_only_for_svd_hanus(tmp_path: Path) -> None:
    text = (
        BASE.replace('"svd-pi"', '"svd-hanus"')
        + """
[grid]
kp = [0.5, 2.0]
controller = ["svd-hanus", "diag-pi"]
[random]
samples = 2
seed = { integers = [0, 100] }
[stability]
beta = "saturation"
"""
    )
    executor = InlineExecutor()
    run_sweep(plan_of(text), tmp_path / "s", executor)
    stability_tasks = [t for t in executor.ran if isinstance(t, sweep_module.StabilityTask)]
    assert len(stability_tasks) == 2  # two svd-hanus gains, whatever the seeds
    frame = load_sweep(tmp_path / "s")
    hanus = frame[frame["controller"] == "svd-hanus"]
    assert len(hanus) == 4
    # Saturation only, K_I > 0: beta has a closed form (docs/stability.md).
    from controllers.stability import saturation_only_closed_form

    for _, row in hanus.iterrows():
        assert row["beta"] == pytest.approx(saturation_only_closed_form(row["kp"]), abs=1e-3)
        assert row["beta_stable"]
    assert frame.loc[frame["controller"] == "diag-pi", "beta"].isna().all()


def test_a_failed_trial_is_a_row_with_its_outcome_and_reason(tmp_path: Path) -> None:
    # A 1 degree angle limit aborts the trial as soon as the limb bends.
    text = BASE + '[grid]\n"safety.angle_limit_deg" = [1.0, 150.0]\n[stability]\nbeta = "off"\n'
    summary = run_sweep(plan_of(text), tmp_path / "s", InlineExecutor())
    assert (summary.ran, summary.failed) == (2, 1)
    frame = load_sweep(tmp_path / "s")
    aborted, completed = frame.iloc[0], frame.iloc[1]
    assert aborted["outcome"] == "abort" and "angle" in aborted["reason"]
    assert aborted["ran_s"] < 3.0
    assert completed["outcome"] == "success"


def test_a_trial_that_raises_is_an_error_row_and_the_sweep_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = sweep_module.run_spec

    def flaky(spec: TrialSpec, path: Path, collector: sweep_module.Collector) -> tuple[str, str]:
        if spec.kp == 2.0 and spec.ki == 1.5:
            raise RuntimeError("the simulator fell over")
        return real(spec, path, collector)

    monkeypatch.setattr(jobs, "run_spec", flaky)
    summary = run_sweep(plan_of(GRID), tmp_path / "s", InlineExecutor())
    assert (summary.ran, summary.failed) == (6, 1)
    frame = load_sweep(tmp_path / "s")
    bad = frame[frame["outcome"] == ERROR]
    assert list(bad["point"]) == [4]
    assert bad.iloc[0]["reason"] == "RuntimeError: the simulator fell over"
    # On resume, a point that could not be run is run again; results are not.
    monkeypatch.setattr(jobs, "run_spec", real)
    executor = InlineExecutor()
    again = run_sweep(plan_of(GRID), tmp_path / "s", executor, resume=True)
    assert (again.ran, again.skipped) == (1, 5)
    assert [t.point.index for t in executor.ran] == [4]
    frame = load_sweep(tmp_path / "s")
    assert len(frame) == 6 and set(frame["outcome"]) == {"success"}


# --- resume and interruption ------------------------------------------------------------


def interrupt_after(count: int, *by: str) -> Callable[[Progress], None]:
    """Interrupt the sweep as Ctrl-C does, or as the CLI's handler of signal ``by`` does."""

    def on_progress(progress: Progress) -> None:
        if progress.done >= count:
            raise KeyboardInterrupt(*by)

    return on_progress


def test_an_interrupted_sweep_keeps_every_finished_row_and_resume_runs_only_the_rest(
    tmp_path: Path,
) -> None:
    plan = plan_of(GRID)
    out = tmp_path / "s"
    with pytest.raises(InterruptedByUserError, match="3 of 6 points done") as caught:
        run_sweep(plan, out, InlineExecutor(), batch_rows=100, on_progress=interrupt_after(3))
    assert caught.value.exit_code == 130
    kept = load_sweep(out)
    assert list(kept["point"]) == [0, 1, 2]
    assert kept.attrs["sweep"]["runs"][0]["status"] == "interrupted"

    executor = InlineExecutor()
    summary = run_sweep(plan, out, executor, resume=True)
    assert (summary.skipped, summary.ran) == (3, 3)
    assert [t.point.index for t in executor.ran] == [3, 4, 5]
    # No point was run twice: across every part file, each point has exactly one row.
    rows = pd.concat(pd.read_parquet(p) for p in SweepStore(out).part_files("trials"))
    assert sorted(rows["point"]) == list(range(6))
    assert len(load_sweep(out)) == 6
    runs = load_sweep(out).attrs["sweep"]["runs"]
    assert [r["status"] for r in runs] == ["interrupted", "finished"]
    # Resuming a finished sweep runs nothing.
    executor = InlineExecutor()
    assert run_sweep(plan, out, executor, resume=True).ran == 0 and executor.ran == []


def test_a_point_a_stop_signal_interrupted_keeps_no_row_and_resume_runs_it_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = plan_of(GRID)
    out = tmp_path / "s"
    real = jobs.run_spec
    calls: list[int] = []

    def interrupted_third(
        spec: TrialSpec, path: Path | None, collector: jobs.Collector
    ) -> tuple[str, str]:
        calls.append(1)
        if len(calls) == 3:  # the signal reached the worker while this trial ran
            return "interrupted", "interrupted by SIGTERM"
        return real(spec, path, collector)

    monkeypatch.setattr(jobs, "run_spec", interrupted_third)
    with pytest.raises(InterruptedByUserError, match="2 of 6 points done"):
        run_sweep(plan, out, InlineExecutor(), batch_rows=100)
    assert list(load_sweep(out)["point"]) == [0, 1]  # no row for the interrupted point
    monkeypatch.setattr(jobs, "run_spec", real)
    executor = InlineExecutor()
    summary = run_sweep(plan, out, executor, resume=True)
    assert (summary.skipped, summary.ran) == (2, 4)
    rows = pd.concat(pd.read_parquet(p) for p in SweepStore(out).part_files("trials"))
    assert sorted(rows["point"]) == list(range(6))  # each point exactly once
    assert set(rows["outcome"]) == {"success"}


@pytest.mark.parametrize(("by", "code"), [("SIGTERM", 143), ("SIGHUP", 129)])
def test_a_signal_stops_a_sweep_as_ctrl_c_does_with_its_own_exit_code(
    tmp_path: Path, by: str, code: int
) -> None:
    out = tmp_path / "s"
    with pytest.raises(InterruptedByUserError, match="2 of 6 points done") as caught:
        run_sweep(plan_of(GRID), out, InlineExecutor(), on_progress=interrupt_after(2, by))
    assert (caught.value.by, caught.value.exit_code) == (by, code)
    assert list(load_sweep(out)["point"]) == [0, 1]


def test_resume_refuses_another_plan_and_a_new_sweep_refuses_a_used_folder(
    tmp_path: Path,
) -> None:
    out = tmp_path / "s"
    run_sweep(plan_of(GRID), out, InlineExecutor())
    with pytest.raises(ConfigError, match="already holds a sweep; pass --resume"):
        run_sweep(plan_of(GRID), out, InlineExecutor())
    with pytest.raises(ConfigError, match="holds a sweep of another plan"):
        run_sweep(plan_of(GRID.replace("3.0]", "4.0]")), out, InlineExecutor(), resume=True)
    with pytest.raises(ConfigError, match="holds no sweep to resume"):
        run_sweep(plan_of(GRID), tmp_path / "empty", InlineExecutor(), resume=True)
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="is not empty"):
        run_sweep(plan_of(GRID), tmp_path / "used", InlineExecutor())


def test_a_sweep_folder_in_use_by_another_sweep_is_refused_and_left_as_it_was(
    tmp_path: Path,
) -> None:
    """Two ``--resume`` at once would run the same points twice and overwrite each other's
    parts and manifest: the second is refused before it reads anything."""
    plan = plan_of(GRID)
    out = tmp_path / "s"
    with pytest.raises(InterruptedByUserError):
        run_sweep(plan, out, InlineExecutor(), batch_rows=100, on_progress=interrupt_after(3))
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with folder_lock(out, "a sweep"):  # another process's run, as the kernel sees it
        executor = InlineExecutor()
        with pytest.raises(FolderInUseError, match=rf"{out} is in use: daq process {os.getpid()}"):
            run_sweep(plan, out, executor, resume=True)
        assert executor.ran == []
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert run_sweep(plan, out, InlineExecutor(), resume=True).ran == 3  # the lock is gone


def test_a_new_sweep_takes_an_empty_folder_and_leaves_nothing_when_refused(
    tmp_path: Path,
) -> None:
    out = tmp_path / "new"
    with pytest.raises(ConfigError, match="holds no sweep to resume"):
        run_sweep(plan_of(GRID), out, InlineExecutor(), resume=True)
    assert not out.exists()  # the folder made for the lock is removed again
    out.mkdir()
    assert run_sweep(plan_of(GRID), out, InlineExecutor()).ran == 6


def test_load_sweep_of_a_folder_that_is_not_a_sweep(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="is not a sweep folder"):
        load_sweep(tmp_path)


def test_plant_axes_change_the_simulated_limb(tmp_path: Path) -> None:
    text = (
        BASE + '[grid]\n"plant.actuators.heating_time_s" = [0.5, 3.0]\n[stability]\nbeta = "off"\n'
    )

    run_sweep(plan_of(text), tmp_path / "s", InlineExecutor(), keep_recordings=True)
    frame = load_sweep(tmp_path / "s")
    plants = [
        daq.load(path).attrs["trial"]["driver"]["plant"]["actuators"]["heating_time_s"]
        for path in frame["recording"]
    ]
    assert plants == [0.5, 3.0]
    assert frame["yaw_error_deg"].iloc[0] != frame["yaw_error_deg"].iloc[1]
    assert math.isfinite(frame["yaw_error_deg"].iloc[1])


# --- the command line -------------------------------------------------------------------


def test_cli_refuses_a_real_limb_in_one_line_and_writes_nothing(
    tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(BASE + 'driver = "serial"\ndriver_options = { port = "/dev/ttyACM0" }\n')
    result = cli("sweep", plan, "--out", tmp_path / "out")
    assert result.code == 1
    assert result.err.startswith("error: ") and result.err.count("\n") == 1
    assert "never runs on a real limb" in result.err and "Traceback" not in result.err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not both"),
        (["--workers", "0"], "--workers must be between 1 and 256"),
        (["--resume"], "--resume needs the sweep's folder"),
        (["--max-trials", "0"], "--max-trials must be at least 1"),
        (["--security", "s.toml"], "--security is for --scheduler"),
        (
            ["--scheduler", "tcp://127.0.0.1:1", "--security", "s.toml"],
            "--security needs a tls:// --scheduler address, got tcp://127.0.0.1:1",
        ),
    ],
)
def test_cli_option_errors(
    tmp_path: Path, cli: Callable[..., CliResult], args: list[str], problem: str
) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(GRID)
    result = cli("sweep", plan, *args)
    assert result.code == 1 and problem in result.err and result.err.count("\n") == 1


def test_cli_dry_run_and_list(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(GRID)
    result = cli("sweep", plan, "--dry-run")
    assert result.code == 0, result.err
    assert result.out.splitlines() == [
        f"{plan}: 6 points; axes: kp (2), ki (3)",
        "all 6 points valid",
    ]
    listed = cli("sweep", "--list")
    assert listed.code == 0 and "robust-vs-measured" in listed.out
    missing = cli("sweep", tmp_path / "nope.toml")
    assert missing.code == 1 and "no such sweep plan" in missing.err


def test_a_security_file_names_the_client_tls_files_beside_it(tmp_path: Path) -> None:
    for name in ("ca.pem", "client.pem", "client.key"):
        (tmp_path / name).write_text("PEM")
    security = tmp_path / "security.toml"
    security.write_text(
        'tls_ca_file = "ca.pem"\ntls_client_cert = "client.pem"\n'
        f'tls_client_key = "{tmp_path / "client.key"}"\n'
    )
    assert sweep_module.read_security(security) == {
        "tls_ca_file": str(tmp_path / "ca.pem"),
        "tls_client_cert": str(tmp_path / "client.pem"),
        "tls_client_key": str(tmp_path / "client.key"),
    }


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ('tls_ca_file = "ca.pem"\n', 'needs tls_client_cert = "FILE.pem"'),
        ('tls_ca_file = "ca.pem"\ntls_client_cert = "nope.pem"\n', "tls_client_cert: no such file"),
        ('tls_ca_file = "ca.pem"\ntls_client_cert = 3\n', "tls_client_cert must name a file"),
        ('tls_ca_file = "ca.pem"\ntls_cert = "ca.pem"\n', "unknown key 'tls_cert'"),
        ("tls_ca_file = \n", "is not valid TOML"),
    ],
)
def test_a_bad_security_file_is_one_clear_line(
    tmp_path: Path, cli: Callable[..., CliResult], text: str, problem: str
) -> None:
    (tmp_path / "ca.pem").write_text("PEM")
    security = tmp_path / "security.toml"
    security.write_text(text)
    plan = tmp_path / "plan.toml"
    plan.write_text(GRID)
    out = tmp_path / "s"
    args = ("--out", out, "--scheduler", "tls://127.0.0.1:1", "--security", security)
    assert_one_clear_line(cli("sweep", plan, *args), f"{security}: ", problem)
    assert not out.exists()
    missing = cli("sweep", plan, *args[:-1], tmp_path / "none.toml")
    assert_one_clear_line(missing, "none.toml: no such security file")


def test_a_tls_scheduler_without_a_security_file_takes_dask_s_own_configuration(
    tmp_path: Path,
) -> None:
    import dask
    from distributed import Security

    from daq.cli.sweep import _Cluster

    cluster = _Cluster(None, "tls://127.0.0.1:1", None)
    with pytest.raises(ConfigError, match="speaks TLS: give --security FILE"):
        cluster._credentials(Security)
    ca, cert = tmp_path / "ca.pem", tmp_path / "me.pem"
    tls = {"distributed.comm.tls.ca-file": str(ca), "distributed.comm.tls.client.cert": str(cert)}
    with dask.config.set(tls):
        security = cluster._credentials(Security)
    assert (security.tls_ca_file, security.tls_client_cert) == (str(ca), str(cert))


HUGE_AXIS = ", ".join(f"{0.001 * i:.3f}" for i in range(1, 2001))
HUGE = BASE + f"[grid]\nkp = [{HUGE_AXIS}]\nki = [{HUGE_AXIS}]\n[stability]\nbeta = 'off'\n"


def test_a_huge_plan_is_counted_from_its_axes_and_refused_in_one_line(
    tmp_path: Path, cli: Callable[..., CliResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    def never(plan: sweep_module.SweepPlan) -> list[sweep_module.Point]:
        raise AssertionError("the plan was expanded")

    monkeypatch.setattr(gridplan, "expand", never)
    plan = tmp_path / "huge.toml"
    plan.write_text(HUGE)
    assert parse_plan(HUGE, "huge", "huge.toml", check=False).size == 4_000_000
    with pytest.raises(ConfigError, match="4,000,000 trials is more than the limit of 100,000"):
        parse_plan(HUGE, "huge", "huge.toml")

    dry = cli("sweep", plan, "--dry-run")  # the count first, then the same refusal as a run
    assert dry.out == f"{plan}: 4000000 points; axes: kp (2000), ki (2000)\n"
    refusal = f"{plan}: 4,000,000 trials is more than the limit of 100,000"
    assert_one_clear_line(dry, refusal, "raise it with --max-trials 4000000")
    out = tmp_path / "s"
    assert_one_clear_line(cli("sweep", plan, "--out", out), refusal, "--max-trials 4000000")
    assert not out.exists()


def test_max_trials_sets_the_limit(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(GRID)
    refused = cli("sweep", plan, "--dry-run", "--max-trials", "5")
    assert_one_clear_line(refused, "6 trials is more than the limit of 5", "--max-trials 6")
    allowed = cli("sweep", plan, "--dry-run", "--max-trials", "6")
    assert allowed.code == 0 and "all 6 points valid" in allowed.out


def test_run_sweep_checks_a_plan_parsed_unchecked_before_writing_anything(tmp_path: Path) -> None:
    plan = parse_plan(BASE + "[grid]\nkp = [0.5, -1.0]\n", "p", "p.toml", check=False)
    assert not plan.checked
    with pytest.raises(ConfigError, match="point 1: kp must be"):
        run_sweep(plan, tmp_path / "s", InlineExecutor())
    assert not (tmp_path / "s").exists()
    assert plan_of(GRID).checked


def test_plant_sample_is_an_axis_of_plausible_limbs(tmp_path: Path) -> None:
    text = """
[trial]
controller = "svd-hanus"
reference = "figure8"
duration_s = 3
[grid]
kp = [1.0, 2.0]
[random]
samples = 2
plant_sample = { integers = [1, 1000] }
"""
    points = expand(plan_of(text))
    assert len(points) == 4
    drawn = {p.settings["driver_options"]["plant_sample"] for p in points}
    assert len(drawn) == 2 and all(isinstance(n, int) and 1 <= n < 1000 for n in drawn)
    specs = [build_spec(p, "plan") for p in points if p.values["kp"] == 1.0]
    assert [s.driver_options["plant_sample"] for s in specs] == [
        p.values["plant_sample"] for p in points if p.values["kp"] == 1.0
    ]
    # Two plausible limbs under the same trial and seed: the limb, not the noise, differs.
    traces = []
    for n, spec in enumerate(specs):
        result = run_trial(spec, tmp_path / f"limb{n}.mcap")
        assert result.outcome.exit_status == "success"
        traces.append(daq.load(tmp_path / f"limb{n}.mcap")[["yaw_deg", "pitch_deg"]].to_numpy())
    assert not np.array_equal(traces[0], traces[1])


# --- each point checked once, on the client ---------------------------------------------


def test_workers_run_the_spec_checked_on_the_client_and_build_none_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    built: list[int] = []
    real_build = sweep_module.build_spec

    def counting(point: sweep_module.Point, where: str) -> TrialSpec:
        built.append(point.index)
        return real_build(point, where)

    monkeypatch.setattr(gridplan, "build_spec", counting)
    plan = plan_of(GRID)
    assert built == list(range(6)) and plan.trials is not None  # checked once, when parsed
    ran: list[TrialSpec] = []
    real_run = sweep_module.run_spec

    def recording(
        spec: TrialSpec, path: Path, collector: sweep_module.Collector
    ) -> tuple[str, str]:
        ran.append(spec)
        return real_run(spec, path, collector)

    monkeypatch.setattr(jobs, "run_spec", recording)
    executor = InlineExecutor()
    run_sweep(plan, tmp_path / "s", executor)
    assert built == list(range(6))  # no point was built or checked again to run it
    assert all(a is b.spec for a, b in zip(ran, plan.trials, strict=True))
    # What a Dask worker gets is the task pickled: the same spec, the same row.
    import pickle

    rows = load_sweep(tmp_path / "s")
    task = pickle.loads(pickle.dumps(executor.ran[4]))
    assert task.spec == plan.trials[4].spec
    again = sweep_module.run_point(task)
    for key in ("yaw_error_deg", "pitch_error_deg", "saturation_share", "samples", "outcome"):
        assert again[key] == rows.loc[4, key], key
    assert built == list(range(6))


def test_a_bad_point_is_refused_in_one_line_before_anything_runs(
    tmp_path: Path, cli: Callable[..., CliResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    started: list[object] = []
    monkeypatch.setattr(jobs, "run_point", started.append)
    import daq.cli.sweep

    def no_cluster(*args: object) -> None:
        started.append("a cluster")  # the check failed to stop it: no cluster may start
        raise KeyboardInterrupt

    monkeypatch.setattr(daq.cli.sweep, "_Cluster", no_cluster)
    plan = tmp_path / "plan.toml"
    plan.write_text(BASE + "[grid]\nkp = [0.5, 2.0, -1.0]\n")
    result = cli("sweep", plan, "--out", tmp_path / "out")
    assert_one_clear_line(result, "point 2", "kp must be a number from 0 to")
    assert started == [] and not (tmp_path / "out").exists()
    dry = cli("sweep", plan, "--dry-run")
    assert_one_clear_line(dry, "point 2", "kp must be")


def test_rows_equal_a_direct_run_trial_of_the_same_settings(tmp_path: Path) -> None:
    text = (
        BASE.replace('reference = "step"', 'reference = "figure8"')
        + """
[grid]
kp = [0.5, 2.0]
"safety.input_limit" = [0.6, 1.0]
[random]
samples = 2
seed = { integers = [0, 1000] }
plant_sample = { integers = [1, 1000] }
[stability]
beta = "off"
"""
    )
    plan = plan_of(text)
    run_sweep(plan, tmp_path / "s", InlineExecutor())
    rows = load_sweep(tmp_path / "s")
    assert len(rows) == 8 and rows["yaw_error_deg"].nunique() == 8
    for point in expand(plan):
        # As `daq run` would run these settings: the spec from the table of settings alone.
        spec = TrialSpec.from_mapping(dict(point.settings))
        path = tmp_path / f"direct-{point.index}.mcap"
        assert run_trial(spec, path).outcome.exit_status == "success"
        direct = daq.analysis.metrics.summary(daq.load(path))
        row = rows.iloc[point.index]
        assert row["point_id"] == point.point_id
        for key in ("yaw_error_deg", "pitch_error_deg", "saturation_share", "samples"):
            assert row[key] == direct[key], (point.index, key)
        assert row["ran_s"] == direct["duration_s"] and row["outcome"] == direct["exit_status"]


@pytest.mark.parametrize(("engine", "files"), [("kernel", [".json"]), ("loop", [".json", ".mcap"])])
def test_scratch_files_are_deleted_after_each_trial_whatever_happens(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, engine: str, files: list[str]
) -> None:
    """A point's scratch files: its limb's plant file, and a recording it does not keep
    only where the trial runs on the timing loop (on the kernel it is scored from arrays)."""
    import daq.trial.engine

    if engine == "loop":
        monkeypatch.setattr(daq.trial.engine, "kernel_blockers", lambda *a, **k: ["the test"])
    text = (
        BASE + '[grid]\n"plant.actuators.heating_time_s" = [0.5, 3.0]\n[stability]\nbeta = "off"\n'
    )
    seen: list[list[str]] = []
    real = sweep_module.run_spec
    scratch = sweep_module.scratch_folder()

    def looking(
        spec: TrialSpec, path: Path | None, collector: sweep_module.Collector
    ) -> tuple[str, str]:
        assert Path(spec.driver_options["plant"]).parent == scratch
        assert path is None if engine == "kernel" else path is not None and path.parent == scratch
        result = real(spec, path, collector)
        seen.append(sorted(p.suffix for p in scratch.iterdir()))
        if len(seen) == 2:
            raise RuntimeError("the simulator fell over")
        return result

    monkeypatch.setattr(jobs, "run_spec", looking)
    run_sweep(plan_of(text), tmp_path / "s", InlineExecutor())
    assert seen == [files, files]  # one task's files at a time
    assert list(load_sweep(tmp_path / "s")["outcome"]) == ["success", ERROR]
    assert list(scratch.iterdir()) == []  # the failed one's too


def test_warm_up_runs_a_short_trial_and_leaves_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    plan = plan_of(GRID)
    assert plan.trials is not None
    checked = plan.trials[0]
    task = sweep_module.Task(checked.point, checked.spec, checked.plant, None)
    durations: list[float] = []
    real = sweep_module.run_spec

    def short(spec: TrialSpec, path: Path, collector: sweep_module.Collector) -> tuple[str, str]:
        durations.append(spec.duration_s)
        return real(spec, path, collector)

    monkeypatch.setattr(jobs, "run_spec", short)
    sweep_module.warm_up(task)
    assert durations == [0.1] and list(sweep_module.scratch_folder().iterdir()) == []


# --- progress ---------------------------------------------------------------------------


def test_progress_off_a_terminal_is_a_line_every_few_seconds_and_one_at_the_end() -> None:
    import io

    from rich.console import Console

    from daq.cli.sweep import _Display

    stream = io.StringIO()
    now = [0.0]
    display = _Display(
        False, Console(file=stream, force_terminal=False), every_s=5.0, clock=lambda: now[0]
    )
    assert not display.terminal
    progress = Progress(total=10, skipped=2)
    display.update(progress)  # nothing done yet: nothing to say
    for second in range(8):
        now[0] = float(second)
        progress.done += 1
        progress.failed += second == 3
        display.update(progress)
    display.stop()
    lines = stream.getvalue().splitlines()
    assert [line.split(",")[0] for line in lines] == [
        "sweep: 3 of 10 done",  # the first finished trial, at 0 s
        "sweep: 8 of 10 done",  # 5 s later
        "sweep: 10 of 10 done",  # the end
    ]
    assert "1 failed" in lines[1] and "trials/s" in lines[1] and "left" in lines[1]
    assert "left" not in lines[2]
    assert "\x1b" not in stream.getvalue()  # no control codes in a log


def test_a_stream_that_has_gone_ends_the_display_not_the_sweep() -> None:
    import errno
    import io

    from rich.console import Console

    from daq.cli.sweep import _Display

    class HungUp(io.StringIO):
        writes = 0

        def write(self, text: str) -> int:
            HungUp.writes += 1
            raise OSError(errno.EIO, "Input/output error")

    display = _Display(False, Console(file=HungUp(), force_terminal=False), clock=lambda: 0.0)
    progress = Progress(total=3, done=1)
    display.update(progress)  # the first line fails: the display stops drawing
    progress.done = 2
    display.update(progress)
    display.stop()
    assert HungUp.writes == 1


def test_progress_is_silent_when_quiet_and_says_nothing_twice() -> None:
    import io

    from rich.console import Console

    from daq.cli.sweep import _Display

    stream = io.StringIO()
    quiet = _Display(True, Console(file=stream, force_terminal=False), clock=lambda: 0.0)
    progress = Progress(total=2, done=2)
    quiet.update(progress)
    quiet.stop()
    assert stream.getvalue() == ""
    once = _Display(False, Console(file=stream, force_terminal=False), clock=lambda: 0.0)
    once.update(progress)
    once.stop()  # the last line already said where it ended
    assert stream.getvalue().count("\n") == 1
