"""``daq report --compare``: groups by recorded settings, statistics over repetitions, the
ranking per reference, and bad input."""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daq.campaign.schedule import builtin_schedules, load_schedule
from daq.trial.spec import TrialSpec
from tests.support import CliResult, assert_one_clear_line, write_recording

Cli = Callable[..., CliResult]


def offset(yaw: float, pitch: float) -> Callable[[float, np.ndarray], tuple[float, float]]:
    """A limb that lags its reference by a constant: mean |r − y| is |yaw|, |pitch|."""
    return lambda t, r: (float(r[0]) - yaw, float(r[1]) - pitch)


def figure8(controller: str, seed: int, **changes: Any) -> TrialSpec:
    return TrialSpec(
        controller=controller, reference="figure8", duration_s=2.0, seed=seed, **changes
    )


def groups(result: CliResult) -> list[dict[str, Any]]:
    assert result.code == 0, result.err
    document = json.loads(result.out)
    assert document["ranked_by"].startswith("mean of yaw and pitch mean |r - y|")
    found: list[dict[str, Any]] = document["groups"]
    return found


def test_groups_are_ranked_by_their_mean_error_with_the_sample_std(cli: Cli, tmp_path) -> None:
    errors = {"svd-hanus": [(1.0, 2.0), (2.0, 3.0), (3.0, 4.0)], "diag-pi": [(5.0, 1.0)] * 2}
    errors["svd-pi"] = [(-2.5, 0.5), (-1.5, 1.5)]  # signs: the error is |r − y|
    for controller, per_seed in errors.items():
        for seed, (yaw, pitch) in enumerate(per_seed):
            spec = figure8(controller, seed)
            write_recording(tmp_path / f"{controller}-{seed}.mcap", spec, offset(yaw, pitch))
    found = groups(cli("report", tmp_path, "--compare", "-f", "json"))
    # Scores (mean of the two axes' means): svd-pi 1.5, svd-hanus 2.5, diag-pi 3.0.
    assert [(g["rank"], g["controller"]) for g in found] == [
        (1, "svd-pi"),
        (2, "svd-hanus"),
        (3, "diag-pi"),
    ]
    for group in found:
        per_seed = errors[group["controller"]]
        assert group["repetitions"] == len(per_seed)
        assert group["seeds"] == list(range(len(per_seed)))
        for index, axis in enumerate(("yaw", "pitch")):
            values = [abs(e[index]) for e in per_seed]
            assert group[f"{axis}_mae_deg_mean"] == pytest.approx(statistics.mean(values))
            assert group[f"{axis}_mae_deg_std"] == pytest.approx(statistics.stdev(values))
        assert group["score_deg"] == pytest.approx(
            (group["yaw_mae_deg_mean"] + group["pitch_mae_deg_mean"]) / 2
        )


def test_saturation_share_is_averaged_over_the_repetitions(cli: Cli, tmp_path: Path) -> None:
    for seed, share in enumerate((0.2, 0.4, 0.9)):
        write_recording(
            tmp_path / f"{seed}.mcap", figure8("svd-pi", seed), offset(1, 1), saturated_share=share
        )
    (group,) = groups(cli("report", tmp_path, "--compare", "-f", "json"))
    assert group["saturation_share_mean"] == pytest.approx(0.5)
    assert group["saturation_share_std"] == pytest.approx(statistics.stdev([0.2, 0.4, 0.9]))


def test_groups_follow_the_recorded_settings_not_the_labels(cli: Cli, tmp_path: Path) -> None:
    same = offset(1.0, 1.0)
    # Same settings, different labels and seeds: one group.
    write_recording(tmp_path / "a.mcap", figure8("svd-hanus", 1, label="first"), same)
    write_recording(tmp_path / "b.mcap", figure8("svd-hanus", 2, label="second"), same)
    # The same label on other gains, and on another reference: groups of their own.
    write_recording(tmp_path / "c.mcap", figure8("svd-hanus", 1, label="first", kp=0.5), same)
    write_recording(
        tmp_path / "d.mcap", figure8("svd-hanus", 1, label="first", amplitude_deg=30.0), same
    )
    # A default amplitude given explicitly is the same reference (as recorded); another
    # plausible limb is another repetition.
    write_recording(tmp_path / "e.mcap", figure8("svd-hanus", 3, amplitude_deg=45.0), same)
    limb = figure8("svd-hanus", 4, driver_options={"plant_sample": 2})
    write_recording(tmp_path / "f.mcap", limb, same)
    # An unset driver option recorded as null (daq run) is the same as one left out.
    unset = figure8("svd-hanus", 5, driver_options={"plant": None, "faults": None})
    write_recording(tmp_path / "g.mcap", unset, same)
    found = groups(cli("report", tmp_path, "--compare", "-f", "json"))
    by_recordings = sorted(sorted(g["recordings"]) for g in found)
    assert by_recordings == [
        ["a.mcap", "b.mcap", "e.mcap", "f.mcap", "g.mcap"],
        ["c.mcap"],
        ["d.mcap"],
    ]
    references = {g["reference"] for g in found}
    assert references == {"figure8 45° 20 s", "figure8 30° 20 s"}
    gains = {g["gains"] for g in found if g["reference"] == "figure8 45° 20 s"}
    assert gains == {"K_P 2, K_I 1.5", "K_P 0.5, K_I 1.5"}


def test_the_table_prints_each_reference_ranked_with_its_spread(cli: Cli, tmp_path) -> None:
    for seed, yaw in enumerate((1.0, 3.0)):
        write_recording(tmp_path / f"h{seed}.mcap", figure8("svd-hanus", seed), offset(yaw, 0))
        write_recording(tmp_path / f"o{seed}.mcap", figure8("open-loop", seed), offset(9, 9))
    result = cli("report", tmp_path, "--compare")
    assert result.code == 0, result.err
    lines = result.out.splitlines()
    assert "Ranked per reference by the score" in lines[0] and "sample standard" in lines[0]
    assert any("figure8 45° 20 s: ranking" in line for line in lines)
    first = next(line for line in lines if "svd-hanus" in line).split()
    second = next(line for line in lines if "open-loop" in line).split()
    assert first[:2] == ["1", "svd-hanus"] and second[:2] == ["2", "open-loop"]
    assert "2.00 ± 1.41" in " ".join(first)  # yaw: mean of 1 and 3, sample std √2
    assert "9.00 ± 0.00" in " ".join(second)
    assert "none" in second  # open loop has no gains


def first_order(tau: float) -> Callable[[float, np.ndarray], tuple[float, float]]:
    """A limb that follows the step on at 1 s as a first-order lag and, like an SMA limb
    whose coils have cooled, stays bent after it."""

    def measured(t: float, r: np.ndarray) -> tuple[float, float]:
        value = 30.0 * (1 - math.exp(-(t - 1.0) / tau)) if t >= 1.0 else 0.0
        return value, value

    return measured


def test_steps_add_the_step_response_beside_the_papers_signed_error(cli: Cli, tmp_path) -> None:
    spec = TrialSpec(
        controller="svd-hanus",
        reference="step",
        amplitude_deg=30.0,
        step_on_s=1.0,
        step_off_s=9.0,
        duration_s=10.0,
    )
    for seed in (1, 2):
        write_recording(tmp_path / f"{seed}.mcap", spec.with_changes(seed=seed), first_order(0.5))
    (group,) = groups(cli("report", tmp_path, "--compare", "-f", "json"))
    for axis in ("yaw", "pitch"):
        assert group[f"{axis}_rise_time_s_mean"] == pytest.approx(0.5 * math.log(9), abs=1e-3)
        assert group[f"{axis}_settling_time_s_mean"] == pytest.approx(0.5 * math.log(20), abs=1e-3)
        assert group[f"{axis}_overshoot_pct_mean"] == 0.0
        # The paper's signed mean over its window (1.2-9 s): 30·e^(−(t−1)/τ) on average.
        t = np.arange(120, 901) / 100
        expected = float(np.mean(30 * np.exp(-(t - 1.0) / 0.5)))
        assert group[f"{axis}_step_error_deg_mean"] == pytest.approx(expected, rel=1e-6)
        assert group[f"{axis}_steady_state_error_deg_mean"] == pytest.approx(0.0, abs=1e-3)
    table = cli("report", tmp_path, "--compare")
    assert "step response" in table.out and "settling s" in table.out
    assert "into ±5%" in table.out


def test_a_step_that_never_settles_in_one_repetition_has_no_mean_settling_time(
    cli: Cli, tmp_path: Path
) -> None:
    spec = TrialSpec(reference="step", step_on_s=1.0, step_off_s=9.0, duration_s=10.0)
    write_recording(tmp_path / "a.mcap", spec, first_order(0.5))
    # τ = 3 s reaches 90 % at 6.9 s but ±5 % only at 9.0 s, after the 8 s hold.
    write_recording(tmp_path / "b.mcap", spec.with_changes(seed=1), first_order(3.0))
    (group,) = groups(cli("report", tmp_path, "--compare", "-f", "json"))
    assert group["yaw_settling_time_s_mean"] is None
    assert group["yaw_rise_time_s_mean"] == pytest.approx((0.5 + 3.0) * math.log(9) / 2, abs=1e-3)
    table = cli("report", tmp_path, "--compare").out
    rows = [line.split() for line in table.splitlines() if line.split()[:1] == ["1"]]
    yaw = next(cells for cells in rows if "yaw" in cells)  # the step response's first row
    # After the axis: step error, rise and overshoot (each "mean ± std"), then settling.
    assert yaw[yaw.index("yaw") + 10] == "-"


def test_trials_that_did_not_complete_are_left_out_and_named(cli: Cli, tmp_path: Path) -> None:
    write_recording(tmp_path / "ok.mcap", figure8("svd-pi", 1), offset(1, 1))
    aborted = figure8("svd-pi", 2)
    write_recording(tmp_path / "bad.mcap", aborted, offset(50, 50), exit_status="abort")
    result = cli("report", tmp_path, "--compare", "-f", "json")
    (group,) = groups(result)
    assert group["repetitions"] == 1 and group["yaw_mae_deg_mean"] == pytest.approx(1.0)
    assert group["yaw_mae_deg_std"] is None  # one repetition: no spread
    assert json.loads(result.out)["left_out"] == ["bad.mcap: abort"]
    assert "bad.mcap: abort: did not complete, left out of the ranking" in result.err


def test_csv_and_markdown_hold_the_ranking(cli: Cli, tmp_path: Path) -> None:
    write_recording(tmp_path / "a.mcap", figure8("svd-pi", 1), offset(2, 4))
    write_recording(tmp_path / "b.mcap", figure8("diag-pi", 1), offset(1, 1))
    csv = cli("report", tmp_path, "--compare", "-f", "csv").out.splitlines()
    assert csv[0].startswith("reference,rank,controller,gains,repetitions,score_deg")
    assert csv[1].split(",")[1:3] == ["1", "diag-pi"]
    markdown = cli("report", tmp_path, "--compare", "-f", "markdown").out
    assert "| figure8 45° 20 s | 2 | svd-pi | K_P 2, K_I 1.5 | 1 | 3.00 |" in markdown


# --- bad input ----------------------------------------------------------------------------


def test_a_folder_without_recordings_is_one_clear_error(cli: Cli, tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("nothing here")
    assert_one_clear_line(cli("report", tmp_path, "--compare"), "holds no .mcap recordings")


def test_a_folder_of_nonsense_is_one_clear_error(cli: Cli, tmp_path: Path) -> None:
    (tmp_path / "x.mcap").write_bytes(b"not a recording at all")
    assert_one_clear_line(cli("report", tmp_path, "--compare"), "x.mcap")


def test_nonsense_beside_recordings_is_named_after_the_ranking(cli: Cli, tmp_path) -> None:
    write_recording(tmp_path / "a.mcap", figure8("svd-pi", 1), offset(1, 1))
    (tmp_path / "junk.mcap").write_text("junk")
    result = cli("report", tmp_path, "--compare")
    line = assert_one_clear_line(result, "junk.mcap", "reported the other 1")
    assert line.startswith("error: ")
    assert "1   svd-pi" in result.out  # the readable recording is ranked all the same


def test_a_folder_where_no_trial_completed_is_one_clear_error(cli: Cli, tmp_path) -> None:
    write_recording(tmp_path / "a.mcap", figure8("svd-pi", 1), offset(1, 1), exit_status="fail")
    assert_one_clear_line(
        cli("report", tmp_path, "--compare"), "nothing to rank", "completed", "a.mcap: fail"
    )


def test_paper_and_compare_together_is_one_clear_error(cli: Cli, tmp_path: Path) -> None:
    write_recording(tmp_path / "a.mcap", figure8("svd-pi", 1), offset(1, 1))
    assert_one_clear_line(cli("report", tmp_path, "--compare", "--paper"), "choose one")


# --- the built-in schedule ------------------------------------------------------------------


def test_the_controllers_schedule_repeats_each_controller_and_reference_over_seeds() -> None:
    assert builtin_schedules()["controllers"].startswith("The four controllers")
    trials = load_schedule("controllers").trials  # by name, even beside controllers/
    cells: dict[tuple[str, str], list[int]] = {}
    settings: dict[tuple[str, str], set[str]] = {}
    for spec in trials:
        key = (spec.controller, json.dumps(spec.make_reference().describe(), sort_keys=True))
        cells.setdefault(key, []).append(spec.seed)
        rest = spec.to_dict() | {"seed": None, "label": None}
        settings.setdefault(key, set()).add(json.dumps(rest, sort_keys=True))
    controllers = {controller for controller, _ in cells}
    assert controllers == {"svd-hanus", "svd-pi", "diag-pi", "open-loop"}
    kinds = {json.loads(reference)["kind"] for _, reference in cells}
    assert kinds == {"paper", "circle", "step"}
    assert len(cells) == 12
    for key, seeds in cells.items():
        assert len(seeds) >= 3 and len(set(seeds)) == len(seeds), key  # distinct seeds
        assert len(settings[key]) == 1, key  # the repetitions differ in their seed alone
    # Kept fast: at most a couple of minutes of simulated time per controller.
    assert sum(spec.duration_s for spec in trials) <= 4 * 3 * 3 * 20


def test_a_small_schedule_runs_and_ranks_end_to_end(cli: Cli, tmp_path: Path) -> None:
    schedule = tmp_path / "small.toml"
    trials = "".join(
        f'[[trial]]\ncontroller = "{c}"\nseed = {seed}\n\n'
        for c in ("svd-hanus", "open-loop")
        for seed in (1, 2)
    )
    schedule.write_text(
        '# two controllers, two seeds\n[defaults]\nreference = "step"\namplitude_deg = 20\n'
        "step_on_s = 0.5\nstep_off_s = 3.5\nduration_s = 4\n\n" + trials
    )
    out = tmp_path / "runs"
    assert cli("schedule", schedule, "--out", out).code == 0
    found = groups(cli("report", out, "--compare", "-f", "json"))
    assert {g["controller"] for g in found} == {"svd-hanus", "open-loop"}
    assert all(g["repetitions"] == 2 and g["seeds"] == [1, 2] for g in found)
    assert [g["rank"] for g in found] == [1, 2]
    assert found[0]["score_deg"] <= found[1]["score_deg"]
    for group in found:  # the ranked numbers are the report's own, per recording
        rows = json.loads(cli("report", *(out / r for r in group["recordings"]), "-f", "json").out)
        assert group["saturation_share_mean"] == pytest.approx(
            statistics.mean(row["saturation_share"] for row in rows)
        )
        assert group["yaw_step_error_deg_mean"] == pytest.approx(
            statistics.mean(row["yaw_error_deg"] for row in rows)
        )
