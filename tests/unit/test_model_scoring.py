"""Honest scoring of the simulated limb: nothing is estimated from the outputs scored."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daq.model import fit
from daq.sim.params import LimbParams, with_overrides
from tests.support import assert_one_clear_line, synthetic_run


def test_the_offset_comes_only_from_unscored_samples(tmp_path: Path) -> None:
    run = fit.load_csv_pair(*synthetic_run(tmp_path, 1, seconds=6))
    predicted = fit.simulate_run(LimbParams(), run)
    placed = fit.place(predicted, run)
    rest = fit.rest_samples(run)
    assert rest.any() and not (rest & placed.scored).any()
    assert np.all(run.output_times[rest] < fit.first_command_time(run))
    # Changing every scored output leaves the offset, and so the prediction, unchanged.
    changed = fit.Run(
        run.name,
        run.command_times,
        run.commands,
        run.output_times,
        np.where(placed.scored[:, None], run.outputs + 50.0, run.outputs),
    )
    again = fit.place(predicted, changed)
    assert np.array_equal(again.offset, placed.offset)
    assert np.array_equal(again.predicted, placed.predicted)
    assert fit.score_prediction(predicted, changed).rms_yaw_deg > 40


def test_a_constant_at_the_data_mean_does_not_score_well_strictly(tmp_path: Path) -> None:
    """Under the old rule (offset = mean residual) predicting nothing scores the data's
    spread; the strict rule charges the distance from rest as well."""
    run = fit.load_csv_pair(*synthetic_run(tmp_path, 2, seconds=10))
    nothing = fit.hold_first(run)
    lenient = fit.score(fit.residuals(nothing, run, "mean"))
    strict = fit.score_prediction(nothing, run)
    spread = np.std(run.outputs[run.valid], axis=0)
    assert lenient.rms_yaw_deg == pytest.approx(spread[0], rel=1e-6)
    assert strict.rms_yaw_deg > lenient.rms_yaw_deg


def test_without_samples_before_the_first_command_the_first_sample_is_the_rest(
    tmp_path: Path,
) -> None:
    u_path, y_path = synthetic_run(tmp_path, 3, seconds=5)
    commands = np.loadtxt(u_path, delimiter=",")
    commands[:, 0] -= commands[0, 0] - 0.01  # the first command before the first sample
    np.savetxt(u_path, commands, delimiter=",", fmt="%.5f")
    run = fit.load_csv_pair(u_path, y_path)
    assert np.flatnonzero(fit.rest_samples(run)).tolist() == [0]
    assert fit.check(LimbParams(), run).dropped == {"stalled": 0, "rest": 1}


def test_stalled_rows_are_counted_as_dropped(tmp_path: Path) -> None:
    u_path, y_path = synthetic_run(tmp_path, 4, seconds=8)
    y = np.loadtxt(y_path, delimiter=",")
    y[50:, 1:] = (30.0, 35.0)  # frozen from 5 s on
    np.savetxt(y_path, y, delimiter=",", fmt="%.4f")
    score = fit.check(LimbParams(), fit.load_csv_pair(u_path, y_path))
    stalled = len(y) - 50 + 7  # with the 0.7 s ramp before the freeze
    assert score.dropped["stalled"] == stalled
    assert score.rows == len(y) and score.samples == len(y) - stalled - score.dropped["rest"]


def test_check_out_writes_every_log_time_so_the_score_can_be_recomputed(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    u_path, y_path = synthetic_run(tmp_path, 5, seconds=8)
    y = np.loadtxt(y_path, delimiter=",")
    y[60:, 1:] = (30.0, 35.0)  # a stall, so some rows are not scored
    np.savetxt(y_path, y, delimiter=",", fmt="%.4f")
    out = tmp_path / "sim.csv"
    result = cli(
        "model", "check", "--inputs", u_path, "--outputs", y_path, "--out", out, "-f", "json"
    )
    assert result.code == 0, result.err
    row = json.loads(result.out)
    assert out.read_text().splitlines()[0] == "time_s,yaw_deg,pitch_deg"
    simulated = np.loadtxt(out, delimiter=",", skiprows=1)
    assert len(simulated) == len(y) == row["rows"]
    assert np.allclose(simulated[:, 0], y[:, 0], atol=1e-6)
    # Recompute independently: drop the stall (+ ramp) and the rows before the first command.
    first_command = np.loadtxt(u_path, delimiter=",")[0, 0]
    scored = (y[:, 0] >= first_command) & (np.arange(len(y)) < 60 - 7)
    error = simulated[scored, 1:] - y[scored, 1:]
    assert scored.sum() == row["samples"]
    assert np.sqrt(np.mean(error**2, axis=0)) == pytest.approx(
        [row["rms_yaw_deg"], row["rms_pitch_deg"]], abs=1e-3
    )
    # The rest rows sit at the offset, which is their mean.
    rest = y[:, 0] < first_command
    assert np.allclose(simulated[rest, 1:], y[rest, 1:].mean(axis=0), atol=1e-3)


def test_check_out_must_be_a_csv_and_nothing_is_written_on_bad_input(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    u_path, y_path = synthetic_run(tmp_path, 6, seconds=4)
    bad = tmp_path / "sim.txt"
    assert_one_clear_line(
        cli("model", "check", "--inputs", u_path, "--outputs", y_path, "--out", bad), ".csv"
    )
    y_path.write_text("0.1,1,2\n0.1,1,2\n")
    out = tmp_path / "sim.csv"
    result = cli("model", "check", "--inputs", u_path, "--outputs", y_path, "--out", out)
    assert_one_clear_line(result, "time_s must increase")
    assert not out.exists() and not bad.exists()
    assert_one_clear_line(
        cli("model", "check", "--inputs", u_path, "--outputs", y_path, "--offset", "mean"),
        "unknown offset 'mean'",
    )


def test_a_relaxing_offset_starts_at_the_rest_samples_and_decays_towards_zero(
    tmp_path: Path,
) -> None:
    run = fit.load_csv_pair(*synthetic_run(tmp_path, 7, seconds=8))
    predicted = fit.simulate_run(LimbParams(), run)
    held = fit.place(predicted, run)
    # 0 holds the offset for the whole run: the same samples, bit for bit.
    neutral = fit.place(predicted, run, relax_per_s=0.0)
    assert np.array_equal(neutral.predicted, held.predicted)
    assert np.allclose(held.predicted - predicted, held.offset, rtol=0.0, atol=1e-12)
    relaxing = fit.place(predicted, run, relax_per_s=0.25)
    assert np.array_equal(relaxing.offset, held.offset)
    assert np.array_equal(relaxing.scored, held.scored)
    rest = fit.rest_samples(run)
    since = np.maximum(run.output_times - run.output_times[rest].max(), 0.0)
    left = (relaxing.predicted - predicted) / held.offset
    assert np.allclose(left, np.exp(-0.25 * since)[:, None], rtol=1e-12)
    assert np.allclose(relaxing.predicted[rest], held.predicted[rest])
    assert np.all(np.abs(relaxing.predicted - predicted)[-1] < 0.2 * np.abs(held.offset))
    # Still nothing from the scored outputs: changing them leaves the prediction as it was.
    changed = fit.Run(
        run.name,
        run.command_times,
        run.commands,
        run.output_times,
        np.where(relaxing.scored[:, None], run.outputs - 30.0, run.outputs),
    )
    again = fit.place(predicted, changed, relax_per_s=0.25)
    assert np.array_equal(again.predicted, relaxing.predicted)


def test_check_scores_with_the_plant_s_offset_relaxation_and_says_so(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    """A limb whose logged offset relaxes: the plant that knows it scores better, and
    ``daq model check`` states the rule it placed the offset by, relaxation included."""
    truth = with_overrides(LimbParams(), bend={"offset_relax_per_s": 0.3})
    u_path, y_path = synthetic_run(tmp_path, 8, seconds=12, params=truth)
    plants = {"held": tmp_path / "held.json", "relaxing": tmp_path / "relaxing.json"}
    with_overrides(truth, bend={"offset_relax_per_s": 0.0}).save(plants["held"])
    truth.save(plants["relaxing"])
    rows = {}
    for name, plant in plants.items():
        args = ("model", "check", "--inputs", u_path, "--outputs", y_path, "--plant", plant)
        result = cli(*args, "-f", "json")
        assert result.code == 0, result.err
        rows[name] = json.loads(result.out)
    assert rows["held"]["offset"]["rule"] == fit.OFFSET_RULES["rest"]
    assert rows["held"]["offset"]["relax_per_s"] == 0.0
    assert rows["relaxing"]["offset"]["relax_per_s"] == 0.3
    assert "exp(-0.3/s" in rows["relaxing"]["offset"]["rule"]
    assert rows["relaxing"]["rms_pitch_deg"] < 0.6 < 5 < rows["held"]["rms_pitch_deg"]
    table = cli(
        "model", "check", "--inputs", u_path, "--outputs", y_path, "--plant", plants["relaxing"]
    )
    assert "offset relaxes towards 0 as exp(-0.3/s" in table.out
