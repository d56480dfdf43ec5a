"""Closed-loop calibration: re-running recorded trials, the joint fit, the calibrated
controller model, plausible limbs and ``daq model validate`` — on small inputs."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import daq
from daq.core.errors import ConfigError
from daq.model.closedloop import (
    LoopUnknowns,
    best_start_scale,
    closed_loop_divisors,
    fit_joint,
    load_closed_loop,
    load_data,
    rerun,
    rerun_batch,
)
from daq.sim.model import (
    SHIPPED_CALIBRATED_MATRIX,
    calibrated_matrix,
    computed_calibrated_matrix,
    identified_gain_matrix,
)
from daq.sim.params import DEFAULT_PLANT_FILE, LimbParams, Uncertainty, with_overrides
from daq.sim.uncertainty import sample
from daq.trial.spec import TrialSpec
from tests.support import assert_one_clear_line, synthetic_run


def record(cli: Callable[..., Any], out: Path, *args: str) -> Path:
    result = cli("run", "-q", "--out", out, *args)
    assert result.code == 0, result.err
    return out


def identified_times(scale: float) -> str:
    g = np.array(identified_gain_matrix(LimbParams())) * scale
    a, b, c, d = (float(v) for v in g.ravel())
    return f"{a!r},{b!r};{c!r},{d!r}"


def test_the_written_down_calibrated_matrix_is_the_shipped_limbs() -> None:
    # If the shipped limb is refitted, this says what to write in SHIPPED_CALIBRATED_MATRIX.
    assert computed_calibrated_matrix(LimbParams()) == SHIPPED_CALIBRATED_MATRIX
    assert computed_calibrated_matrix(LimbParams.load(DEFAULT_PLANT_FILE)) == (
        SHIPPED_CALIBRATED_MATRIX
    )


def test_the_simulated_limb_defaults_to_the_calibrated_controller_model() -> None:
    spec = TrialSpec(duration_s=1.0)
    assert spec.plant_units == "calibrated"
    assert spec.plant_matrix_deg == calibrated_matrix()
    scale = LimbParams().lab_loop.model_scale
    g = np.array(identified_gain_matrix(LimbParams()))
    assert np.allclose(spec.plant_matrix_deg, g * scale, rtol=1e-5)
    assert spec.make_controller().describe()["plant"]["units"] == "identified"
    real = TrialSpec(driver="serial", driver_options={"port": "/dev/null"}, duration_s=1.0)
    assert real.plant_units == "si" and real.plant_matrix_deg is None
    # Recorded whole, so a replay runs the same model.
    again = TrialSpec.from_mapping(spec.to_dict())
    assert again.plant_matrix_deg == spec.plant_matrix_deg


def test_re_running_our_own_closed_loop_recording_reproduces_it(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    """Same limb, same seed, same controller and reference: the same samples."""
    # Half the identified gain: exact in binary, so the re-run's model is the recorded one.
    path = record(
        cli, tmp_path / "cl.mcap", "-t", "figure8", "-d", "4", "--plant-units", "identified",
        "--plant-matrix", identified_times(0.5),
    )  # fmt: skip
    log = load_closed_loop(path)
    assert log.controller == "svd-hanus" and log.kp == 2.0 and not log.imported
    y = rerun(log, LimbParams(), LoopUnknowns(model_scale=0.5))
    assert np.max(np.abs(y - log.outputs)) < 1e-9
    # Another controller model re-runs differently.
    other = rerun(log, LimbParams(), LoopUnknowns(model_scale=0.2))
    assert np.max(np.abs(other - log.outputs)) > 1.0


def test_the_joint_fit_recovers_the_controller_model_scale(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    quiet = tmp_path / "quiet.json"
    from daq.model.closedloop import noiseless

    noiseless(LimbParams()).save(quiet)
    logs = []
    for i, traj in enumerate(("figure8", "circle")):
        path = record(
            cli, tmp_path / f"{traj}.mcap", "-t", traj, "-d", "6", "--plant", str(quiet),
            "--plant-units", "identified", "--plant-matrix", identified_times(0.3),
            "--thermal-max-duty", "1", "--seed", str(i),
        )  # fmt: skip
        logs.append(load_closed_loop(path))
    limb = noiseless(LimbParams())
    start = best_start_scale(logs, limb, LoopUnknowns())
    assert 0.1 < start < 1.0  # the grid's nearest points
    result = fit_joint([], logs, limb, free_set=(), start_scale=start)
    assert result.unknowns.model_scale == pytest.approx(0.3, rel=0.02)
    assert result.params.lab_loop.model_scale == result.unknowns.model_scale
    names = result.params.uncertainty.names
    assert names == ("lab_loop.log10_model_scale",) and result.params.uncertainty.std[0] >= 0
    fitted = rerun_batch(logs[0], noiseless(LimbParams()), result.unknowns)
    assert np.sqrt(np.mean((fitted - logs[0].outputs) ** 2)) < 0.5


def test_the_joint_fit_frees_and_recovers_how_much_quicker_the_closed_loop_limb_is(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    """Logs of a limb heating and cooling twice as quickly as the fit's start: the joint
    fit, from the a priori 1, finds the thermal time scale (0.5) and the controller model."""
    from daq.model import fit
    from daq.model.closedloop import noiseless

    limb = noiseless(with_overrides(LimbParams(), actuators={"thermal_time_scale": 1.0}))
    quick = tmp_path / "quick.json"
    with_overrides(limb, actuators={"thermal_time_scale": 0.5}).save(quick)
    logs = []
    for traj in ("figure8", "circle"):
        path = record(
            cli, tmp_path / f"{traj}.mcap", "-t", traj, "-d", "6", "--plant", str(quick),
            "--plant-units", "identified", "--plant-matrix", identified_times(0.3),
            "--thermal-max-duty", "1",
        )  # fmt: skip
        logs.append(load_closed_loop(path))
    start = best_start_scale(logs, limb, LoopUnknowns())
    result = fit_joint([], logs, limb, free_set=fit.THERMAL_TIME_SCALE, start_scale=start)
    assert result.params.actuators.thermal_time_scale == pytest.approx(0.5, rel=0.03)
    assert result.params.uncertainty.names[0] == "actuators.thermal_time_scale"
    fitted = rerun_batch(logs[0], result.params, result.unknowns)
    assert np.sqrt(np.mean((fitted - logs[0].outputs) ** 2)) < 0.5
    # Unless told otherwise the joint fit frees it with the plant's other parameters.
    default = fit_joint([], logs, limb, start_scale=start, max_nfev=1)
    assert "actuators.thermal_time_scale" in default.params.uncertainty.names


def test_the_joint_fit_weighs_closed_loop_logs_by_sample_or_by_log() -> None:
    lengths = [90, 600, 1210]  # a 15 s, a 60 s and a 120 s log at 10 Hz
    per_log = [n / d**2 for d, n in zip(closed_loop_divisors(lengths, "log"), lengths, strict=True)]
    assert per_log == pytest.approx([1 / 3] * 3)
    per_sample = closed_loop_divisors(lengths)  # the default, the shipped fit's
    assert per_sample == [math.sqrt(sum(lengths))] * 3
    assert sum(n / d**2 for d, n in zip(per_sample, lengths, strict=True)) == pytest.approx(1)
    with pytest.raises(ConfigError, match="unknown weighting 'equal'"):
        closed_loop_divisors(lengths, "equal")


def test_data_are_sorted_into_open_loop_runs_and_closed_loop_logs(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    synthetic_run(tmp_path, 1, seconds=4)
    record(cli, tmp_path / "ol.mcap", "-c", "open-loop", "-d", "3")
    record(cli, tmp_path / "cl.mcap", "-d", "3")
    runs, logs = load_data([tmp_path], tmp_path / "work")
    assert sorted(r.name for r in runs) == ["ol", "pwm-babble-output-1"]
    assert [log.name for log in logs] == ["cl"]


def test_fit_needs_open_loop_runs(cli: Callable[..., Any], tmp_path: Path) -> None:
    closed = record(cli, tmp_path / "closed.mcap", "-d", "2")
    result = cli("model", "fit", closed, "--out", tmp_path / "p.json")
    assert_one_clear_line(result, "no open-loop runs")
    assert not (tmp_path / "p.json").exists()


def test_an_unknown_closed_loop_weighting_is_refused_before_any_work(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    for command in ("fit", "validate"):
        result = cli("model", command, tmp_path, "--closed-loop-weighting", "equal")
        assert_one_clear_line(result, "unknown weighting 'equal'", "sample, log")
    assert not any(tmp_path.iterdir())


def test_plausible_limbs_are_seeded_valid_draws(cli: Callable[..., Any], tmp_path: Path) -> None:
    base = LimbParams()
    params = type(base)(
        **{
            **{name: getattr(base, name) for name in ("actuators", "transformation", "bend")},
            "sensor": base.sensor,
            "link": base.link,
            "lab_loop": base.lab_loop,
            "uncertainty": Uncertainty(
                names=("bend.gain_deg[0]", "actuators.cooling_time_s"),
                mean=(base.bend.gain_deg[0], base.actuators.cooling_time_s),
                std=(5.0, 3.0),
                correlation=((1.0, 0.5), (0.5, 1.0)),
                method="test",
            ),
        }
    )
    one, again, two = sample(params, 1), sample(params, 1), sample(params, 2)
    assert one == again and one != two and sample(params, 0) == params
    draws = [sample(params, n) for n in range(1, 40)]
    cooling = [d.actuators.cooling_time_s for d in draws]
    assert min(cooling) >= 1.0 and max(cooling) <= 6.0  # the fit's physical bounds
    assert np.std([d.bend.gain_deg[0] for d in draws]) > 1.0
    plant = tmp_path / "plant.json"
    params.save(plant)
    out = record(cli, tmp_path / "s.mcap", "-d", "1", "--plant", str(plant), "--plant-sample", "3")
    recorded = daq.load(out).attrs["trial"]["driver"]["plant"]
    assert recorded["bend"]["gain_deg"][0] == pytest.approx(sample(params, 3).bend.gain_deg[0])
    no_spread = tmp_path / "none.json"
    from dataclasses import replace

    replace(LimbParams(), uncertainty=Uncertainty()).save(no_spread)
    assert_one_clear_line(
        cli("run", "-d", "1", "--plant", no_spread, "--plant-sample", "2", "--out", tmp_path),
        "no uncertainty",
    )
    assert_one_clear_line(
        cli("run", "-d", "1", "--plant-sample", "-1", "--out", tmp_path), "--plant-sample"
    )


def test_validate_reports_held_out_folds_and_the_targets(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    for n in (1, 2):
        synthetic_run(tmp_path, n, seconds=5)
    record(cli, tmp_path / "cl.mcap", "-d", "3")
    result = cli("model", "validate", tmp_path, "--max-evaluations", "1", "-f", "json")
    assert result.code == 0, result.err
    report = json.loads(result.out)
    folds = report["open_loop"]
    assert [f["run"] for f in folds] == ["pwm-babble-output-1", "pwm-babble-output-2"]
    for fold in folds:
        assert fold["run"] not in fold["trained_on"]
        assert {"model", "hold_first_sample", "first_order_lag"} <= set(fold)
    assert [c["log"] for c in report["closed_loop"]] == ["cl"]
    assert {t["target"].split(",")[0].split(":")[0] for t in report["targets"]} >= {
        "open loop",
        "closed loop",
    }
    assert all(isinstance(t["met"], bool) for t in report["targets"])
    table = cli("model", "validate", tmp_path / "pwm_babble1.csv", tmp_path / "nope.csv")
    assert_one_clear_line(table, "nope.csv")


@pytest.fixture(scope="module")
def paper_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from tests.support import paper_data_dir

    data = paper_data_dir()
    if not (data / "trajectories").is_dir() or not (data / "babble").is_dir():
        pytest.skip(f"the paper's raw logs are not at {data} (set DAQ_PAPER_DATA)")
    _, logs = load_data([data], tmp_path_factory.mktemp("paper"))
    return {log.name: log for log in logs}


def _mae(log: Any, params: LimbParams) -> np.ndarray:
    lab = params.lab_loop
    unknowns = LoopUnknowns(lab.model_scale, lab.rate_hz, lab.pi_form)
    return np.asarray(np.abs(log.reference - rerun_batch(log, params, unknowns)).mean(axis=0))


def test_the_shipped_limb_re_runs_the_paper_s_trials_with_their_trends(
    paper_logs: dict[str, Any],
) -> None:
    """On the data it was fitted to (the held-out figures are daq model validate's): higher
    K_P tracks better, faster trajectories track worse, on both axes."""
    assert len(paper_logs) == 8
    shipped = LimbParams()
    assert "closed-loop" in shipped.source and shipped.uncertainty.names
    mae = {}
    for name, log in paper_logs.items():
        key = name.split("output-")[-1].split("_08")[0] if "output" in name else name
        mae[key] = _mae(log, shipped)
    for axis in (0, 1):
        assert mae["2_1-5_slow"][axis] < mae["05_1-5_slow"][axis]
        assert mae["2_1-5_fast"][axis] < mae["05_1-5_fast"][axis]
        assert mae["step_2_1-5"][axis] < mae["step_05_1-5"][axis]
        speeds = [mae[f"2_1-5_{s}"][axis] for s in ("slow", "fast", "vfast", "vvfast")]
        assert speeds == sorted(speeds), speeds


def test_a_re_run_on_the_kernel_reads_what_the_timing_loop_reads(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    """The held-out scores re-run each log on the compiled kernel: with the limb's noise and
    jitter, the same readings as the timing loop's (to 1e-9), and another seed differs."""
    path = record(cli, tmp_path / "cl.mcap", "-t", "figure8", "-d", "4")
    log = load_closed_loop(path)
    unknowns = LoopUnknowns(model_scale=0.3)
    kernel = rerun(log, LimbParams(), unknowns, seed=3)
    loop = rerun(log, LimbParams(), unknowns, seed=3, engine="loop")
    assert np.isfinite(kernel).all() and np.max(np.abs(kernel - loop)) < 1e-9
    assert np.max(np.abs(kernel - rerun(log, LimbParams(), unknowns, seed=4))) > 0.01
    with pytest.raises(ConfigError, match="unknown engine"):
        rerun(log, LimbParams(), unknowns, engine="fast")


def test_re_running_many_logs_is_re_running_each_from_its_own_spec(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    """rerun_many builds each log's spec and reference once: its readings are those of a
    spec, controller and reference (read from the file) built for each log, bit for bit."""
    from daq.drivers.replay import RecordedReference
    from daq.model.closedloop import (
        at_log_times,
        law_of,
        noiseless,
        rerun_many,
        rerun_spec,
        tick_reference,
    )
    from daq.sim.batch import run_closed_loop

    logs = [
        load_closed_loop(record(cli, tmp_path / f"{t}.mcap", "-t", t, "-d", "3", "--kp", kp))
        for t, kp in (("figure8", "2"), ("step", "0.5"))
    ]
    params = with_overrides(LimbParams(), bend={"lag_s": 0.3})
    for scale in (0.2, 0.7):
        unknowns = LoopUnknowns(model_scale=scale)
        fast = rerun_many(logs, params, unknowns)
        for log, got in zip(logs, fast, strict=True):
            spec = rerun_spec(log, params, unknowns)
            ticks = spec.loop_settings().ticks
            reference = tick_reference(RecordedReference(log.path), spec.rate_hz, ticks)
            result = run_closed_loop(
                noiseless(params), law_of(spec.make_controller()), reference,
                rate_hz=spec.rate_hz, ticks=ticks, stall_s=spec.safety.stall_s,
            )  # fmt: skip
            assert np.array_equal(got, at_log_times(log, result.times, result.measured))
    # A probed limb that barely bends has no controller model: its trials cannot start.
    limp = with_overrides(LimbParams(), bend={"gain_deg": (0.0, 0.0)})
    assert all(not y.any() for y in rerun_many(logs, limp, LoopUnknowns()))


def test_the_start_scale_grid_is_re_run_once_for_folds_that_share_it(
    cli: Callable[..., Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from daq.model import joint

    logs = [
        load_closed_loop(record(cli, tmp_path / f"{t}.mcap", "-t", t, "-d", "3"))
        for t in ("figure8", "circle", "step")
    ]
    limb = with_overrides(LimbParams(), bend={"lag_s": 0.25})  # not a plant seen before
    from daq.model.fit import SCALE_BOUNDS

    grid = np.geomspace(*SCALE_BOUNDS, 17)
    costs = [
        np.mean(np.square(joint.closed_loop_residuals(logs[1:], limb, LoopUnknowns(model_scale=s))))
        for s in grid
    ]  # fmt: skip
    re_run: list[int] = []
    parts = joint.closed_loop_parts

    def counted(logs: Any, *rest: Any) -> Any:
        re_run.append(len(logs))
        return parts(logs, *rest)

    monkeypatch.setattr(joint, "closed_loop_parts", counted)
    assert best_start_scale(logs[1:], limb, LoopUnknowns()) == grid[int(np.argmin(costs))]
    assert best_start_scale(logs[:2], limb, LoopUnknowns()) > 0  # another fold: one new log
    assert sum(re_run) == 17 * 3
