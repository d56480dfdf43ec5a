"""A simulated trial on the compiled kernel records what the timing loop records: the same
channels, metadata, samples (to 1e-9) and events (at the same ticks), for every built-in
controller, reference and fault the simulated limb shows; and trials that need the loop
run on it."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from controllers import CONTROLLERS
from daq.core.errors import ConfigError
from daq.core.safety import SafetyLimits
from daq.core.samples import Outcome, TickSample
from daq.recording.memory import MemoryRecording
from daq.recording.reader import load
from daq.trial.engine import choose_engine, kernel_blockers
from daq.trial.spec import TrialSpec, run_trial
from tests.support import EXAMPLE_CONTROLLER, require_example_plugin

FAULTS: dict[str, list[str] | None] = {
    "none": None,
    "stall": ["stall@3"],
    "drop": ["drop=0.3"],
    "delay-spike": ["delay-spike=1.5"],
    "dead-coil": ["dead-coil=u1-@1.5"],
}
REFERENCES = ("step", "figure8", "circle", "paper", "csv")
VOLATILE = ("created_utc", "engine")
"""What differs between two recordings of one trial: when it ran and which engine ran it."""


@pytest.fixture(scope="module")
def commands(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("commands") / "commands.csv"
    path.write_text("time_s,yaw_deg,pitch_deg\n0,0,0\n0.5,20,-10\n2.25,-35,25\n4.0,10,40\n")
    return path


def both_engines(spec: TrialSpec, folder: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    frames = []
    for engine in ("kernel", "loop"):
        path = folder / f"{engine}.mcap"
        result = run_trial(spec, path, engine=engine, overwrite=True)
        assert result.interrupted is None
        frames.append(load(path))
    return frames[0], frames[1]


def assert_same_recording(kernel: pd.DataFrame, loop: pd.DataFrame) -> None:
    assert list(kernel.columns) == list(loop.columns)
    assert list(kernel.dtypes) == list(loop.dtypes)
    assert len(kernel) == len(loop)
    numbers = loop.select_dtypes("number").columns
    a, b = kernel[numbers].to_numpy(float), loop[numbers].to_numpy(float)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b), initial=0.0) <= 1e-9
    others = [c for c in loop.columns if c not in numbers]
    assert kernel[others].equals(loop[others])
    assert kernel.attrs["events"] == loop.attrs["events"]
    assert kernel.attrs["outcome"] == loop.attrs["outcome"]
    trial_k, trial_l = dict(kernel.attrs["trial"]), dict(loop.attrs["trial"])
    assert (trial_k.pop("engine"), trial_l.pop("engine")) == ("kernel", "loop")
    for key in VOLATILE[:1]:
        trial_k.pop(key), trial_l.pop(key)
    assert trial_k == trial_l


@pytest.mark.parametrize("fault", FAULTS)
@pytest.mark.parametrize("reference", REFERENCES)
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_the_kernel_records_what_the_timing_loop_records(
    controller: str, reference: str, fault: str, commands: Path, tmp_path: Path
) -> None:
    settings: dict[str, Any] = {"step_on_s": 0.5, "step_off_s": 4.0} if reference == "step" else {}
    if reference in ("figure8", "circle", "paper"):
        settings["period_s"] = 6.0
    spec = TrialSpec(
        controller=controller,
        reference=str(commands) if reference == "csv" else reference,
        amplitude_deg=None if reference in ("csv", "paper") else 50.0,
        duration_s=6.0,
        seed=11,
        driver_options={"faults": FAULTS[fault]},
        **settings,
    )
    kernel, loop = both_engines(spec, tmp_path)
    assert_same_recording(kernel, loop)
    assert np.ptp(loop["yaw_deg"]) > 5  # it moved
    if fault == "stall":  # the frozen sensor stops the trial, at the same tick both ways
        assert loop.attrs["outcome"]["exit_status"] == "abort"
        assert "sensor stalled" in loop.attrs["outcome"]["reason"]
    if fault == "drop":
        assert (np.diff(loop["sensor_sequence"]) > 1).any()


def test_a_thermal_budget_an_input_limit_and_a_busy_sensor_agree(tmp_path: Path) -> None:
    """Cuts by the input limit and the thermal budget (and their flags), a filtered noisy
    sensor with a deadzone on a creeping limb with antagonist cooling, at 1 kHz."""
    plant = tmp_path / "plant.json"
    from daq.sim.params import LimbParams, with_overrides

    with_overrides(
        LimbParams(),
        sensor={"filter_hz": 30.0, "deadzone_deg": 0.2, "noise_deg": 0.5, "rate_hz": 250.0},
        bend={"creep_gain": 0.4},
        actuators={"antagonist_cooling": 1.2},
        link={"jitter_s": 0.004},
    ).save(plant)
    spec = TrialSpec(
        reference="figure8",
        amplitude_deg=80.0,
        period_s=8.0,
        duration_s=12.0,
        rate_hz=1000.0,
        seed=5,
        driver_options={"plant": str(plant), "faults": ["delay-spike=0.5"]},
        safety=SafetyLimits(input_limit=0.7, thermal_window_s=4.0, thermal_max_mean_duty=0.3),
    )
    kernel, loop = both_engines(spec, tmp_path)
    assert_same_recording(kernel, loop)
    flags = loop["limit_flags"].to_numpy()
    assert (flags & 1).any() and (flags & 2).any()
    assert any(e["kind"] == "thermal" for e in loop.attrs["events"])


@pytest.mark.parametrize(
    ("limits", "why"),
    [
        (SafetyLimits(angle_limit_deg=20.0), "angle limit"),
        (SafetyLimits(sensor_range_deg=15.0, angle_limit_deg=150.0), "sensor fault"),
        (SafetyLimits(silence_s=0.05), "sensor silent"),
    ],
)
def test_the_kernel_stops_where_the_loop_stops_and_says_the_same(
    limits: SafetyLimits, why: str, tmp_path: Path
) -> None:
    faults = ["delay-spike=2"] if why == "sensor silent" else None
    spec = TrialSpec(
        reference="figure8", amplitude_deg=60.0, duration_s=8.0, safety=limits, seed=3,
        driver_options={"faults": faults},
    )  # fmt: skip
    kernel, loop = both_engines(spec, tmp_path)
    assert_same_recording(kernel, loop)
    assert why in loop.attrs["outcome"]["reason"]


def test_subscribers_get_from_the_kernel_what_the_loop_gives_them(tmp_path: Path) -> None:
    spec = TrialSpec(reference="circle", duration_s=3.0, seed=2)
    got = []
    for engine in ("kernel", "loop"):
        collector = MemoryRecording()  # a subscriber that is not the recorder: every tick too
        run_trial(spec, tmp_path / f"{engine}.mcap", subscribers=[collector], engine=engine)
        got.append(collector)
    kernel, loop = got
    assert kernel.outcomes == loop.outcomes and kernel.events == loop.events
    assert len(kernel.samples) == len(loop.samples) == 300
    for a, b in zip(kernel.samples, loop.samples, strict=True):
        assert a.tick == b.tick and a.sensor_sequence == b.sensor_sequence
        assert math.isclose(a.yaw_deg, b.yaw_deg, abs_tol=1e-9)
        assert math.isclose(a.u1, b.u1, abs_tol=1e-9)
    assert kernel.info is not None and loop.info is not None
    assert kernel.info["engine"] == "kernel" and loop.info["engine"] == "loop"


class LiveView:
    live = True
    name = "live server"

    def start(self, info: dict[str, Any]) -> None: ...
    def sample(self, sample: TickSample) -> None: ...
    def event(self, time_s: float, kind: str, message: str) -> None: ...
    def stop(self, outcome: Outcome) -> None: ...


@pytest.mark.parametrize(
    ("changes", "subscribers", "blocker"),
    [
        ({"realtime": True}, (), "real time"),
        ({"rate_hz": 2.0, "duration_s": 5.0}, (), "watchdog"),
        ({"driver": "serial", "driver_options": {"port": "/dev/null"}}, (), "driver 'serial'"),
        ({}, (LiveView(),), "live server must see each tick live"),
    ],
)
def test_what_needs_the_timing_loop_runs_on_it(
    changes: dict[str, Any], subscribers: tuple[Any, ...], blocker: str
) -> None:
    spec = TrialSpec(**{"duration_s": 1.0, **changes})
    assert choose_engine(TrialSpec(duration_s=1.0)) == "kernel"
    assert any(blocker in reason for reason in kernel_blockers(spec, subscribers=subscribers))
    assert choose_engine(spec, subscribers=subscribers) == "loop"
    with pytest.raises(ConfigError, match="--engine kernel cannot run this trial"):
        choose_engine(spec, "kernel", subscribers=subscribers)


def test_a_plug_in_controller_runs_on_the_loop(tmp_path: Path) -> None:
    require_example_plugin()
    spec = TrialSpec(controller=EXAMPLE_CONTROLLER, duration_s=1.0)
    assert f"controller {EXAMPLE_CONTROLLER!r} is a plug-in" in kernel_blockers(spec)
    run_trial(spec, tmp_path / "plugin.mcap")
    assert load(tmp_path / "plugin.mcap").attrs["trial"]["engine"] == "loop"


def test_the_loop_engine_is_forced_and_recorded(tmp_path: Path) -> None:
    spec = TrialSpec(duration_s=1.0)
    run_trial(spec, tmp_path / "loop.mcap", engine="loop")
    run_trial(spec, tmp_path / "auto.mcap")
    assert load(tmp_path / "loop.mcap").attrs["trial"]["engine"] == "loop"
    assert load(tmp_path / "auto.mcap").attrs["trial"]["engine"] == "kernel"
    with pytest.raises(ConfigError, match="unknown engine"):
        run_trial(spec, tmp_path / "x.mcap", engine="fast")


def test_daq_run_says_which_engine_runs_the_trial(cli: Any, tmp_path: Path) -> None:
    import json

    dry = cli("run", "--duration", "2", "--dry-run")
    assert dry.code == 0 and json.loads(dry.out)["engine"] == "kernel"
    forced = cli("run", "--duration", "2", "--dry-run", "--engine", "loop")
    assert json.loads(forced.out)["engine"] == "loop"
    ran = cli("run", "--duration", "2", "--json", "-o", tmp_path / "run.mcap")
    assert ran.code == 0 and json.loads(ran.out.strip().splitlines()[-1])["engine"] == "kernel"
    refused = cli("run", "--duration", "2", "--realtime", "--engine", "kernel", "--dry-run")
    assert refused.code != 0 and "cannot run this trial" in refused.err
