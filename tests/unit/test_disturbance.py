"""Disturbance rejection: the simulated push and gravity, the metrics on known answers, the
lab's disturbance logs imported with their setpoints."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import daq
from daq.analysis.metrics import summary
from daq.analysis.rejection import (
    Settings,
    detect_onsets,
    disturbance_rows,
    find_left_out,
    recovery,
    rejection_summary,
)
from daq.core.errors import ConfigError
from daq.sim.disturbance import Disturbance
from daq.sim.limb import SimulatedLimb
from daq.sim.params import LimbParams
from daq.trial.importer import ImportRequest, import_log
from daq.trial.spec import TrialSpec, run_trial
from tests.support import assert_one_clear_line, paper_data_dir

# -- the metrics on known answers ------------------------------------------------------------


@pytest.mark.parametrize(("peak", "tau"), [(20.0, 0.5), (-12.0, 1.5), (40.0, 0.2)])
def test_a_first_order_recovery_takes_tau_ln_peak_over_band(peak: float, tau: float) -> None:
    t = np.arange(0.0, 10.0, 0.001)
    found_peak, seconds = recovery(t, peak * np.exp(-t / tau), band=5.0)
    assert found_peak == peak
    assert seconds == pytest.approx(tau * math.log(abs(peak) / 5.0), abs=1e-3)


def test_recovery_is_zero_inside_the_band_and_nan_if_never_back() -> None:
    t = np.arange(0.0, 5.0, 0.01)
    assert recovery(t, 3.0 * np.exp(-t), band=5.0) == (3.0, 0.0)
    peak, seconds = recovery(t, 10.0 - 0.5 * t, band=5.0)  # still at 7.5 at the end
    assert peak == 10.0 and math.isnan(seconds)


def frame_of(
    t: np.ndarray, deviation: np.ndarray, target: tuple[float, float], **trial
) -> pd.DataFrame:
    frame = pd.DataFrame(
        {
            "time_s": t,
            "yaw_deg": target[0] + deviation[:, 0],
            "pitch_deg": target[1] + deviation[:, 1],
            "reference_yaw_deg": np.full(len(t), target[0]),
            "reference_pitch_deg": np.full(len(t), target[1]),
        }
    )
    frame.attrs["trial"] = {"spec": {"rate_hz": 100.0}} | trial
    return frame


def test_a_recorded_push_gives_its_peak_recovery_residual_and_lab_mean() -> None:
    t = np.arange(0.0, 20.0, 0.01)
    tau = 0.5
    yaw = np.where(t >= 5.0, 20.0 * np.exp(-(t - 5.0) / tau), 0.0)
    deviation = np.column_stack([yaw, np.full(len(t), -1.0)])
    pushed = {"driver": {"disturbance": {"loads": [{"at_s": 5.0}]}}}
    rows = disturbance_rows(frame_of(t, deviation, (-30.0, -60.0), **pushed))
    by_axis = {row["axis"]: row for row in rows}
    assert len(rows) == 2 and by_axis["yaw"]["source"] == "recorded"
    yaw_row, pitch_row = by_axis["yaw"], by_axis["pitch"]
    assert yaw_row["event_s"] == 5.0 and yaw_row["peak_deg"] == pytest.approx(20.0)
    assert yaw_row["recovery_s"] == pytest.approx(tau * math.log(4.0), abs=0.01)
    # The lab's mean from 5 s into the hold: (20 tau (1 - e^-30) + ~0) / 15 s of samples.
    assert yaw_row["lab_mean_deg"] == pytest.approx(20.0 * tau / 15.0, rel=0.02)
    assert yaw_row["residual_deg"] == pytest.approx(0.0, abs=1e-6)
    assert pitch_row["peak_deg"] == -1.0 and pitch_row["recovery_s"] == 0.0
    assert pitch_row["lab_mean_deg"] == pytest.approx(-1.0)
    assert pitch_row["residual_deg"] == pytest.approx(1.0)
    summary = rejection_summary(frame_of(t, deviation, (-30.0, -60.0), **pushed))
    assert summary["events"] == 1 and summary["yaw_recovered_share"] == 1.0
    window = t >= 5.0
    expected = (np.abs(yaw[window]).mean() + 1.0) / 2
    assert summary["rejection_deg"] == pytest.approx(expected)


def test_a_wider_band_recovers_sooner() -> None:
    t = np.arange(0.0, 20.0, 0.01)
    yaw = np.where(t >= 5.0, 20.0 * np.exp(-(t - 5.0)), 0.0)
    frame = frame_of(
        t,
        np.column_stack([yaw, 0 * t]),
        (0.0, 0.0),
        driver={"disturbance": {"loads": [{"at_s": 5.0}]}},
    )
    rows = disturbance_rows(frame, Settings(band_deg=10.0))
    assert rows[0]["recovery_s"] == pytest.approx(math.log(2.0), abs=0.01)


def test_unrecorded_pushes_are_detected_once_settled_and_a_lone_spike_is_not_one() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    deviation = np.zeros((len(t), 2))
    deviation[5, 0] = 9.0  # before the limb has settled for 1 s
    deviation[30, 1] = 9.0  # one sample: the sensor's noise
    deviation[60:64, 0] = 9.0  # a push
    assert detect_onsets(t, deviation) == [pytest.approx(6.0)]


def test_gaps_and_freezes_are_found_with_the_ramp_around_a_freeze() -> None:
    t = np.concatenate([np.arange(0.0, 5.0, 0.1), np.arange(12.0, 20.0, 0.1)])
    values = np.column_stack([np.sin(t), np.cos(t)])
    frozen = (t >= 14.0) & (t < 16.0)
    values[frozen] = [38.6, 15.0]
    spans = find_left_out(t, values)
    assert [span.kind for span in spans] == ["gap", "freeze"]
    assert spans[0].from_s == pytest.approx(4.9) and spans[0].to_s == pytest.approx(12.0)
    first, last = t[frozen][0], t[frozen][-1]
    assert (spans[1].from_s, spans[1].to_s) == pytest.approx((first - 1.0, last + 1.0))


# -- the load on the simulated limb -----------------------------------------------------------


def test_a_load_is_degrees_of_passive_deflection_of_the_unpowered_limb() -> None:
    limb = SimulatedLimb(LimbParams(), disturbance=Disturbance.parse("step:at=0,yaw=10,pitch=-4"))
    limb.reset()
    limb.advance(1.0)  # no command: the coils stay off
    yaw, pitch = limb.true_angles_deg
    creep = LimbParams().bend.creep_gain * (1 - math.exp(-1.0 / LimbParams().bend.creep_time_s))
    assert yaw == pytest.approx(10.0 * (1 + creep), rel=0.01)
    assert pitch == pytest.approx(-4.0 * (1 + creep), rel=0.01)


def test_pushes_come_on_and_off_at_their_times_and_a_train_repeats_with_its_seed() -> None:
    push = Disturbance.parse("push:at=20,for=1.5,yaw=15")
    assert push is not None
    assert push.moment(19.999, 0, 0) == (0.0, 0.0) and push.moment(20.0, 0, 0) == (15.0, 0.0)
    assert push.moment(21.5, 0, 0) == (0.0, 0.0) and push.next_edge(20.0) == 21.5
    train = "pushes:from=10,every=6,for=1.5,size=15,count=5"
    first, again, other = (Disturbance.parse(train, seed) for seed in (1, 1, 2))
    assert first == again and first != other and first is not None
    assert first.loads[0].at_s == 10.0
    for load in first.loads:
        assert 7.5 <= abs(load.yaw_deg) <= 15 and 7.5 <= abs(load.pitch_deg) <= 15


def test_gravity_straightens_a_hanging_limb_and_pulls_a_level_one_down() -> None:
    hanging = Disturbance.parse("gravity:mount=vertical,sag=10")
    level = Disturbance.parse("gravity:mount=horizontal,sag=10,down=-1")
    assert hanging is not None and level is not None
    yaw, pitch = hanging.moment(0.0, -30.0, 60.0)
    theta = math.radians(60.0)
    assert yaw > 0 and pitch == pytest.approx(-10.0 * (1 - math.cos(theta)) / theta)
    assert hanging.moment(0.0, 0.0, 0.0) == (0.0, 0.0)
    assert level.moment(0.0, 20.0, 0.0) == (0.0, -10.0)


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        ("kick:at=1", "unknown disturbance"),
        ("push:at=1,yaw=3", "needs for="),
        ("push:at=1,for=1,yaw=x", "is not a number"),
        ("step:at=1,roll=3", "is not one of step's settings"),
        ("gravity:mount=sideways", "mount must be one of"),
        ("pulse:at=1,for=1", "loads neither axis"),
    ],
)
def test_a_bad_disturbance_is_one_clear_line(cli, tmp_path: Path, spec: str, fragment: str) -> None:
    result = cli("run", "--disturbance", spec, "-d", "1", "-o", tmp_path, "-q")
    assert_one_clear_line(result, fragment)
    assert not list(tmp_path.iterdir())


def test_a_pushed_trial_records_its_load_as_a_channel_and_events(tmp_path: Path) -> None:
    spec = TrialSpec(
        reference="hold",
        hold_deg=(-30.0, -60.0),
        duration_s=12.0,
        driver_options={"disturbance": ["push:at=8,for=1.5,yaw=15"]},
    )
    frame = daq.load(run_trial(spec, tmp_path / "pushed.mcap").path)
    on = (frame["time_s"] >= 8.0) & (frame["time_s"] < 9.5)
    assert (frame.loc[on, "disturbance_yaw_deg"] == 15.0).all()
    assert (frame.loc[~on, "disturbance_yaw_deg"] == 0.0).all()
    events = [e for e in frame.attrs["events"] if e["kind"] == "disturbance"]
    assert [round(e["time_s"], 2) for e in events] == [8.0, 9.5]
    rows = disturbance_rows(frame)
    yaw = next(row for row in rows if row["axis"] == "yaw")
    assert yaw["source"] == "recorded" and abs(yaw["peak_deg"]) > 5.0  # out of the band
    assert math.isfinite(yaw["recovery_s"])  # and back within it before the trial ends


def test_a_trial_without_a_disturbance_records_as_before(tmp_path: Path) -> None:
    frame = daq.load(run_trial(TrialSpec(duration_s=1.0), tmp_path / "plain.mcap").path)
    assert "disturbance_yaw_deg" not in frame.columns
    spec = frame.attrs["trial"]["spec"]
    assert "hold_deg" not in spec and "setpoints" not in spec
    assert "disturbance" not in spec["driver_options"]
    assert "disturbance" not in frame.attrs["trial"]["driver"]


def test_setpoints_hold_each_target_from_its_time(cli, tmp_path: Path) -> None:
    result = cli(
        "run", "-t", "setpoints", "--at", "0:0,0", "--at", "1:-30,-60", "-d", "2",
        "-o", tmp_path / "s.mcap", "-q",
    )  # fmt: skip
    assert result.code == 0, result.err
    frame = daq.load(tmp_path / "s.mcap")
    before, after = frame[frame["time_s"] < 1.0], frame[frame["time_s"] >= 1.0]
    assert (before["reference_yaw_deg"] == 0).all() and (after["reference_pitch_deg"] == -60).all()
    with pytest.raises(ConfigError, match="must start at >= 0 s and increase"):
        TrialSpec(reference="setpoints", setpoints=((2, 0, 0), (1, 0, 0))).check()


# -- importing the lab's disturbance logs ------------------------------------------------------


def test_a_unix_time_log_imports_with_setpoints_and_its_gaps_and_freezes_left_out(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(0)
    t = np.concatenate([np.arange(0.0, 10.0, 0.1), np.arange(20.0, 30.0, 0.1)])
    y = np.column_stack([-30 + rng.normal(0, 1, len(t)), -60 + rng.normal(0, 1, len(t))])
    y[(t >= 25.0)] = [38.6, 15.0]  # the sensor freezes
    log = tmp_path / "hold.csv"
    np.savetxt(log, np.column_stack([1.6e9 + t, y]), delimiter=",", fmt="%.6f")
    request = ImportRequest(log, setpoints=((0.0, -30.0, -60.0),))
    frame = daq.load(import_log(request, tmp_path / "hold.mcap"))
    left_out = frame.attrs["trial"]["import"]["left_out"]
    assert [span["kind"] for span in left_out] == ["gap", "freeze"]
    assert frame.attrs["trial"]["spec"]["kp"] is None  # no gains in a disturbance log's name
    assert {e["kind"] for e in frame.attrs["events"]} >= {"gap", "freeze"}
    row = summary(frame)
    assert row["yaw_error_deg"] < 2.0  # the frozen 68 degrees off count in no metric
    (yaw,) = [r for r in disturbance_rows(frame) if r["axis"] == "yaw"]
    # The gap (9.9 to 20 s) and the freeze from 1 s before it to the hold's end (30 s).
    assert yaw["left_out_s"] == pytest.approx(10.1 + 6.0, abs=0.01)
    assert abs(yaw["lab_mean_deg"]) < 0.5


LAB = paper_data_dir() / "disturbance"
needs_lab_logs = pytest.mark.skipif(
    not (LAB / "gravity-1.csv").is_file(),
    reason=f"the lab's disturbance logs are not at {LAB} (set DAQ_PAPER_DATA to point at them)",
)


@needs_lab_logs
def test_the_lab_logs_import_and_report_their_figures(cli, tmp_path: Path) -> None:
    gravity = tmp_path / "gravity-1.mcap"
    pushed = tmp_path / "disturbance-rejection.mcap"
    setpoints = {
        gravity: "0:0,0;13.3:-30,-60;33:0,0",
        pushed: "0:nan,nan;54.12:-30,-60;66.45:nan,nan;129.14:-60,-30",
    }
    for out, given in setpoints.items():
        result = cli("import", LAB / f"{out.stem}.csv", "--setpoints", given, "-o", out)
        assert result.code == 0, result.err
    rows = disturbance_rows(daq.load(gravity))
    sag = {r["axis"]: r["lab_mean_deg"] for r in rows if r["setpoint_deg"] in (-30.0, -60.0)}
    assert sag["yaw"] == pytest.approx(0.75, abs=0.01)
    assert sag["pitch"] == pytest.approx(3.77, abs=0.01)  # the limb's weight pulls it short
    frame = daq.load(pushed)
    assert frame.attrs["trial"]["import"]["left_out_s"] == pytest.approx(82.7, abs=0.1)
    holds = {r["hold"]: r for r in disturbance_rows(frame) if r["axis"] == "yaw"}
    assert sorted(holds) == [1, 2] and all(r["source"] == "detected" for r in holds.values())
    report = cli("report", tmp_path, "--metric", "disturbance")
    assert report.code == 0, report.err
    assert "4 gap(s), 3 freeze(s) left out of every metric: 82.7 of 144.3 s" in report.out
