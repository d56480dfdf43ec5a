"""``daq model fit | check | show`` and the calibration behind them."""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daq.cli import main
from daq.model import fit
from daq.sim import model
from daq.sim.params import LimbParams, with_overrides
from tests.support import assert_one_clear_line, paper_data_dir, synthetic_run


# -- stalls and pairing -------------------------------------------------------------------
def test_stalled_segments_and_the_ramp_before_them_are_left_out() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    y = np.column_stack([np.sin(t), np.cos(t)])
    y[60:] = (30.0, 35.0)  # frozen from 6 s on
    y[20:25] = (1.0, 2.0)  # 0.4 s constant: not a stall
    ok = fit.valid_samples(t, y)
    assert ok[:53].all() and not ok[53:].any()  # 0.7 s of ramp before 6.0 s
    only_one_axis = y.copy()
    only_one_axis[60:, 0] = np.arange(40)  # one axis still moving: not stalled
    assert fit.valid_samples(t, only_one_axis).all()


def test_csv_files_pair_by_number(tmp_path: Path) -> None:
    for n in (2, 1):
        synthetic_run(tmp_path, n, seconds=4)
    runs = fit.pair_files([tmp_path])
    assert [r.name for r in runs] == ["pwm-babble-output-1", "pwm-babble-output-2"]
    # The lab's babble format: simulated at the babble runs' thermal speed.
    assert all(r.lab_babble for r in runs)
    (tmp_path / "pwm_babble3.csv").write_text("0.1,0.5,0.5\n")
    with pytest.raises(Exception, match="has no output log for run 3"):
        fit.pair_files([tmp_path])


@pytest.mark.parametrize(
    ("which", "content", "fragments"),
    [
        ("inputs", "0.1,0.5\n", ["expected 3 columns", ":1"]),
        ("inputs", "0.1,0.5,abc\n", ["u2 is not a number"]),
        ("inputs", "0.2,0.5,0.5\n0.1,0.2,0.2\n", ["time_s must increase", ":2"]),
        ("inputs", "", ["has no data rows"]),
        ("inputs", "0.1,2.5,0.5\n", ["within [-1, 1]"]),
        ("outputs", "0.1,1,2\n0.1,1,2\n", ["time_s must increase"]),
        ("outputs", "500,1,2\n501,1,2\n", ["not a matching input/output pair"]),
    ],
)
def test_bad_logs_give_one_clear_line_naming_the_file(
    cli: Callable[..., Any], tmp_path: Path, which: str, content: str, fragments: list[str]
) -> None:
    u_path, y_path = synthetic_run(tmp_path, 1, seconds=4)
    bad = u_path if which == "inputs" else y_path
    bad.write_text(content)
    result = cli("model", "check", "--inputs", u_path, "--outputs", y_path)
    assert_one_clear_line(result, str(bad), *fragments)
    assert_one_clear_line(cli("model", "fit", tmp_path, "--out", tmp_path / "p.json"), str(bad))


def test_fit_refuses_unpaired_and_unknown_files(cli: Callable[..., Any], tmp_path: Path) -> None:
    _, y_path = synthetic_run(tmp_path, 4, seconds=4)
    assert_one_clear_line(cli("model", "fit", y_path), str(y_path), "has no input log for run 4")
    notes = tmp_path / "notes.txt"
    notes.write_text("hello")
    assert_one_clear_line(cli("model", "fit", notes), str(notes), "neither a CSV")
    assert_one_clear_line(cli("model", "fit", tmp_path / "nope.csv"), "no such file")


# -- check and show -----------------------------------------------------------------------
def test_check_scores_the_model_on_its_own_output(cli: Callable[..., Any], tmp_path: Path) -> None:
    u_path, y_path = synthetic_run(tmp_path, 1)
    result = cli("model", "check", "--inputs", u_path, "--outputs", y_path, "--format", "json")
    assert result.code == 0, result.err
    row = json.loads(result.out)
    assert {"rms_yaw_deg", "rms_pitch_deg", "rows", "samples", "dropped", "offset"} <= set(row)
    # 150 rows; the one before the first command (at ~0.1-0.4 s) gives the offset, unscored.
    rest = int(
        np.sum(np.loadtxt(y_path, delimiter=",")[:, 0] < np.loadtxt(u_path, delimiter=",")[0, 0])
    )
    assert rest >= 1
    assert row["rows"] == 150 and row["samples"] == 150 - rest
    assert row["dropped"] == {"stalled": 0, "rest": rest}
    # Sensor noise of 0.3 deg, plus simulation steps: nothing else differs.
    assert 0.2 < row["rms_yaw_deg"] < 0.45 and 0.2 < row["rms_pitch_deg"] < 0.45
    # Another plant fits these logs worse.
    other = tmp_path / "other.json"
    with_overrides(LimbParams(), actuators={"cooling_time_s": 2.0}).save(other)
    worse = json.loads(
        cli("model", "check", "--inputs", u_path, "--outputs", y_path, "--plant", other,
            "-f", "json").out
    )  # fmt: skip
    assert worse["rms_yaw_deg"] > 2 * row["rms_yaw_deg"]
    table = cli("model", "check", "--inputs", u_path, "--outputs", y_path)
    assert "RMS yaw" in table.out and f"{150 - rest} of 150 samples" in table.out
    assert "before its first non-zero command" in table.out
    # A lab CSV log is a babble run: simulated at the babble runs' thermal speed, and said so.
    assert "thermal_time_scale is not applied" in row["thermal_speed"]
    assert "limb: the babble runs' thermal speed" in table.out


def test_check_on_an_open_loop_recording_of_the_simulated_limb(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    out = tmp_path / "ol.mcap"
    result = cli("run", "-c", "open-loop", "-t", "figure8", "-d", "20", "--out", out, "-q")
    assert result.code == 0, result.err
    run = fit.load_recording(out)
    assert run.samples > 1900 and np.abs(run.commands).max() > 0.1
    assert not run.lab_babble  # our own limb: simulated as it ran
    score = fit.check(LimbParams(), run)
    # The same limb, seen through its own noise (0.3 deg), jitter and quantisation.
    assert score.rms_yaw_deg < 0.6 and score.rms_pitch_deg < 0.6
    assert fit.check(with_overrides(LimbParams(), bend={"lag_s": 1.0}), run).rms_yaw_deg > 1.0


def test_show_lists_every_parameter_and_the_loop_gains(cli: Callable[..., Any]) -> None:
    result = cli("model", "show")
    assert result.code == 0, result.err
    for name in ("actuators.cooling_time_s", "transformation.martensite_start", "link.jitter_s"):
        assert name in result.out
    data = json.loads(cli("model", "show", "--format", "json").out)
    gains = {units: info["singular_values"] for units, info in data["loop_gain"].items()}
    assert gains["identified"] == pytest.approx([1.0, 1.0])
    # lab-mm's G is 1000x eq. 2's SI one, so its loop gain is 1000x smaller.
    assert gains["lab-mm"] == pytest.approx([g / 1000 for g in gains["si"]])
    assert gains["si"][0] > 1  # eq. 2 underestimates the (simulated) limb
    assert_one_clear_line(cli("model", "show", "-f", "yaml"), "yaml", "json")


def test_runs_use_the_identified_matrix_and_faults(cli: Callable[..., Any], tmp_path: Path) -> None:
    import daq

    out = tmp_path / "id.mcap"
    result = cli("run", "-t", "step", "-d", "4", "--plant-units", "identified", "--out", out, "-q")
    assert result.code == 0, result.err
    trial = daq.load(out).attrs["trial"]
    expected = model.identified_gain_matrix(LimbParams())
    assert np.allclose(trial["spec"]["plant_matrix_deg"], expected, atol=1e-3)
    assert trial["controller"]["plant"]["units"] == "identified"
    stalled = tmp_path / "stall.mcap"
    result = cli("run", "-d", "10", "--fault", "stall@3", "--out", stalled, "-q")
    assert_one_clear_line(result, "sensor stalled", "30.00, 35.00")
    frame = daq.load(stalled)
    assert frame.attrs["trial"]["driver"]["faults"]["stall_at_s"] == 3.0
    assert_one_clear_line(cli("run", "--fault", "melt", "--out", tmp_path), "unknown fault")
    assert_one_clear_line(
        cli("run", "--plant-matrix", "1,2;3,4", "--out", tmp_path), "--plant-units identified"
    )
    assert_one_clear_line(
        cli("run", "--plant-units", "identified", "--plant-matrix", "1,2;3", "--out", tmp_path),
        "four numbers",
    )


# -- fitting --------------------------------------------------------------------------------
def test_the_fit_recovers_a_known_limb_from_its_own_logs(tmp_path: Path) -> None:
    # The logs' rest offset relaxes with a minute's time constant: the shape fit trains with
    # a constant offset (as daq model fit does), which a faster drift over these 12 s runs
    # would pull the limb away from.
    truth = with_overrides(
        LimbParams(),
        actuators={"cooling_time_s": 3.0},
        bend={"gain_deg": (60.0, 90.0), "offset_relax_per_s": 0.016},
    )
    runs = [fit.load_csv_pair(*synthetic_run(tmp_path, n, 12.0, truth)) for n in (1, 2)]
    result = fit.fit_model(runs)
    # As daq model fit does: the offset's relaxation last and alone.
    relaxed = fit.fit_offset_relax(result.params, runs)
    for run in runs:
        score = fit.check(relaxed, run)
        assert score.rms_yaw_deg < 0.6 and score.rms_pitch_deg < 0.6
    assert result.params.actuators.cooling_time_s == pytest.approx(3.0, rel=0.25)
    assert np.mean(result.params.actuators.strength) == pytest.approx(1.0)


# -- the lab's babble data ------------------------------------------------------------------
@pytest.fixture(scope="session")
def babble_fit(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    """``daq model fit`` on the babble logs, once per session (it takes ~20 s)."""
    babble = paper_data_dir() / "babble"
    if not babble.is_dir():
        pytest.skip(f"the lab's babble logs are not at {babble} (set DAQ_PAPER_DATA)")
    out = tmp_path_factory.mktemp("fit") / "plant.json"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code: object = 0
        try:
            main(["model", "fit", str(babble), "--out", str(out), "--format", "json"])
        except SystemExit as exc:
            code = exc.code or 0
    assert code == 0
    return json.loads(stdout.getvalue()), out


@pytest.mark.slow
def test_fitting_the_babble_logs_alone_gives_the_open_loop_stage(
    babble_fit: tuple[dict[str, Any], Path],
) -> None:
    """The shipped limb is the joint fit (babble and the closed-loop logs, see
    test_model_closed_loop.py); the babble runs alone give its open-loop stage: no creep
    (the a priori base) and no fitted lab loop."""
    report, path = babble_fit
    fitted, shipped = LimbParams.load(path), LimbParams()
    assert fitted.bend.creep_gain == 0.0 and shipped.bend.creep_gain > 0.0
    assert fitted.lab_loop == type(fitted.lab_loop)()
    assert fitted.sensor == shipped.sensor
    assert report["closed_loop"] == [] and "training" in report["scores_on"]
    assert np.mean(fitted.actuators.strength) == pytest.approx(1.0)
    # Pitch gains exceed yaw gains in the babble logs (FACTS: 1.5-2.4x); this fit agrees.
    (yaw1, yaw2), (pitch1, pitch2) = model.identified_gain_matrix(fitted)
    assert abs(pitch1) + abs(pitch2) > abs(yaw1) + abs(yaw2)


def _pooled(runs: list[dict[str, Any]], which: str, axis: str) -> float:
    """The RMS over every scored sample of ``runs`` (each run's RMS weighted by its count)."""
    count = sum(r[which]["samples"] for r in runs)
    return float(np.sqrt(sum(r[which]["samples"] * r[which][axis] ** 2 for r in runs) / count))


CONTINUOUS, BURST = [f"pwm-babble-output-{n}" for n in range(1, 7)], "pwm-babble-output-8"
"""Runs 1-6 babble continuously; run 8 bursts and rests, the regime the lab identified its
plant from (FACTS, "More of the lab's logs"). Run 7 is of the burst kind too."""


@pytest.mark.slow
def test_the_babble_fit_uses_every_aligned_run_and_leaves_out_stalls(
    babble_fit: tuple[dict[str, Any], Path],
) -> None:
    report, _ = babble_fit
    runs = {r["run"]: r for r in report["runs"]}
    assert sorted(runs) == sorted([*CONTINUOUS, "pwm-babble-output-7", BURST])
    # Set 7 lines up only under a stretched time axis (FACTS): left out of the fit.
    assert runs["pwm-babble-output-7"]["time_scale"] == pytest.approx(1.5, abs=0.1)
    assert not runs["pwm-babble-output-7"]["used_in_fit"]
    assert all(r["used_in_fit"] for name, r in runs.items() if not name.endswith("7"))
    # Stalls in sets 4-6 are left out: ~600 usable samples in sets 1-6 (FACTS).
    assert 550 < sum(runs[name]["model"]["samples"] for name in CONTINUOUS) < 650
    # Run 8's output freezes after its first 266 samples (FACTS): the rest is left out.
    assert 240 < runs[BURST]["model"]["samples"] <= 266
    assert runs[BURST]["model"]["dropped"]["stalled"] > 800
    assert report["pooled"]["model"]["samples"] == sum(
        r["model"]["samples"] for r in runs.values() if r["used_in_fit"]
    )


@pytest.mark.slow
def test_the_babble_fit_beats_the_first_order_baseline_on_the_continuous_runs(
    babble_fit: tuple[dict[str, Any], Path],
) -> None:
    report, _ = babble_fit
    runs = [r for r in report["runs"] if r["run"] in CONTINUOUS]
    for axis, margin in (("rms_pitch_deg", 0.7), ("rms_yaw_deg", 1.0)):
        assert _pooled(runs, "model", axis) < margin * _pooled(runs, "baseline", axis)


@pytest.mark.slow
def test_the_babble_fit_beats_the_first_order_baseline_on_the_burst_run_in_pitch(
    babble_fit: tuple[dict[str, Any], Path],
) -> None:
    report, _ = babble_fit
    (burst,) = [r for r in report["runs"] if r["run"] == BURST]
    assert burst["model"]["rms_pitch_deg"] < burst["baseline"]["rms_pitch_deg"]


@pytest.mark.slow
@pytest.mark.xfail(
    reason="the limb's structure does not hold the bend a burst leaves: on the burst run the "
    "fitted limb's yaw error exceeds the first-order lag's, even on training data",
    strict=True,
)
def test_the_babble_fit_beats_the_first_order_baseline_on_the_burst_run_in_yaw(
    babble_fit: tuple[dict[str, Any], Path],
) -> None:
    report, _ = babble_fit
    (burst,) = [r for r in report["runs"] if r["run"] == BURST]
    assert burst["model"]["rms_yaw_deg"] < burst["baseline"]["rms_yaw_deg"]


@pytest.mark.slow
def test_check_prints_each_babble_run_s_rms(
    cli: Callable[..., Any], babble_fit: tuple[dict[str, Any], Path]
) -> None:
    report, _ = babble_fit
    babble = paper_data_dir() / "babble"
    for row in report["runs"]:
        n = row["run"].rsplit("-", 1)[1]
        result = cli(
            "model", "check", "--inputs", babble / f"pwm_babble{n}.csv",
            "--outputs", babble / f"pwm-babble-output-{n}.csv", "--format", "json",
            "--plant", babble_fit[1],
        )  # fmt: skip
        assert result.code == 0, result.err
        checked = json.loads(result.out)
        for key in ("rms_yaw_deg", "rms_pitch_deg", "rows", "samples"):
            assert checked[key] == pytest.approx(row["model"][key], abs=2e-3)
        assert checked["dropped"] == row["model"]["dropped"]


def test_fit_refuses_recordings_it_cannot_learn_from(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    closed = tmp_path / "closed.mcap"
    assert cli("run", "-d", "2", "--out", closed, "-q").code == 0
    assert_one_clear_line(cli("model", "fit", closed, "--out", tmp_path / "p.json"), "closed-loop")
    assert not (tmp_path / "p.json").exists()


def test_the_thermal_time_scale_starts_at_1_and_the_babble_stage_leaves_it_there(
    tmp_path: Path,
) -> None:
    """The babble alone cannot tell how much quicker the closed-loop logs' limb is: the
    open-loop stage leaves the scale at the a priori 1 (the joint fit frees it, see
    test_model_closed_loop.py)."""
    (free,) = fit.THERMAL_TIME_SCALE
    assert free.dotted == "actuators.thermal_time_scale" and free.low < 1.0 < free.high
    assert free.dotted not in {f.dotted for f in (*fit.FREE, *fit.CREEP)}
    assert fit.a_priori().actuators.thermal_time_scale == 1.0
    assert LimbParams().actuators.thermal_time_scale < 1.0  # the shipped joint fit's
    runs = [fit.load_csv_pair(*synthetic_run(tmp_path, n, seconds=4)) for n in (1, 2)]
    stage = fit.fit_model(runs, fit.a_priori(), max_nfev=2)
    assert stage.params.actuators.thermal_time_scale == 1.0


def test_the_tried_antagonist_cooling_entry_sets_its_parameter_and_is_not_fitted_by_default() -> (
    None
):
    """``fit.ANTAGONIST_COOLING`` (docs/decisions/0002) names a real parameter within its
    bounds; the shipped structure does not fit it, so ``daq model fit`` keeps it at 0."""
    (free,) = fit.ANTAGONIST_COOLING
    assert free.low == 0.0 < free.starts[0] < free.high
    params = fit.to_params([0.7], LimbParams(), fit.ANTAGONIST_COOLING)
    assert params.actuators.antagonist_cooling == 0.7
    assert free.dotted not in {f.dotted for f in (*fit.FREE, *fit.CREEP)}
    assert LimbParams().actuators.antagonist_cooling == 0.0


def test_the_offset_relaxation_is_fitted_last_and_alone_and_recovers_a_known_rate(
    tmp_path: Path,
) -> None:
    """``fit.fit_offset_relax`` (run by daq model fit and validate after every other fit)
    recovers a known relaxation and gives 0 when the offset is held; ``fit.OFFSET_RELAX``
    fitted with the strict training offset does too. The shipped fits keep it out of
    their free sets (a mean training offset absorbs it)."""
    (free,) = fit.OFFSET_RELAX
    assert free.low == 0.0 < free.starts[0] < free.high
    assert free.dotted not in {f.dotted for f in (*fit.FREE, *fit.CREEP)}
    assert LimbParams().bend.offset_relax_per_s > 0.0
    held = with_overrides(LimbParams(), bend={"offset_relax_per_s": 0.0})
    truth = with_overrides(LimbParams(), bend={"offset_relax_per_s": 0.2})
    (tmp_path / "r").mkdir()
    (tmp_path / "s").mkdir()
    relaxing = fit.load_csv_pair(*synthetic_run(tmp_path / "r", 9, seconds=12, params=truth))
    steady = fit.load_csv_pair(*synthetic_run(tmp_path / "s", 9, seconds=12, params=held))
    alone = fit.fit_offset_relax(held, [relaxing])
    assert alone.bend.offset_relax_per_s == pytest.approx(0.2, rel=0.1)
    assert replace_relax(alone, 0.0) == held
    assert fit.fit_offset_relax(truth, [steady]).bend.offset_relax_per_s < 0.01
    strict = fit.fit_model([relaxing], held, free_set=fit.OFFSET_RELAX, offset="rest")
    assert strict.params.bend.offset_relax_per_s == pytest.approx(0.2, rel=0.1)
    assert fit.check(alone, relaxing).rms_pitch_deg < 0.6
    assert fit.check(held, relaxing).rms_pitch_deg > 5.0


def replace_relax(params: LimbParams, relax: float) -> LimbParams:
    return with_overrides(params, bend={"offset_relax_per_s": relax})


# -- the fits' simulation ---------------------------------------------------------------------
def test_the_fits_simulation_is_the_limbs_bit_for_bit_when_its_fractions_are_kept(
    tmp_path: Path,
) -> None:
    """daq.model.staged keeps each run's coil fractions for a bend-only change: the samples
    are daq.sim.model.simulate's exactly, for random plants (creep, antagonist cooling, a
    quicker closed-loop limb), babble runs or not, the fractions reused or computed."""
    from daq.model import staged

    run = fit.load_csv_pair(*synthetic_run(tmp_path, 1, seconds=8))
    rng = np.random.default_rng(7)
    for trial in range(12):
        vector = [rng.uniform(f.low, f.high) for f in fit.JOINT]
        params = fit.to_params(vector, LimbParams(), fit.JOINT)
        if trial % 3 == 0:
            params = with_overrides(params, actuators={"antagonist_cooling": 0.7})
        bent = with_overrides(params, bend={"stiffening": params.bend.stiffening + 0.1,
                                            "lag_s": params.bend.lag_s * 1.01})  # fmt: skip
        for babble in (True, False):
            run.lab_babble = babble
            for plant in (params, bent, params):
                expected = model.simulate(
                    plant, run.command_times, run.commands, run.output_times,
                    dt=fit.FIT_DT_S, babble=babble,
                )  # fmt: skip
                assert np.array_equal(fit.simulate_run(plant, run), expected)
    # The bend-only change found the fractions kept: one entry per plant's thermal constants.
    kept = [key for key in staged._FRACTIONS if key[0] == id(run)]
    assert 0 < len(kept) <= 2 * 12
