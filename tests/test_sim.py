from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daq.errors import InputFileError
from daq.sim.limb import LimbPhysics, SimulatedLimb
from daq.sim.params import LimbParams, with_overrides


def quiet(**link: float) -> LimbParams:
    return with_overrides(LimbParams(), sensor={"noise_deg": 0.0}, link=link or {})


def test_heating_is_faster_than_cooling() -> None:
    physics = LimbPhysics(LimbParams())
    dt = 0.001
    rise = fall = None
    for k in range(10_000):
        physics.step(np.array([1.0, 0, 0, 0]), dt)
        if rise is None and physics.state.activation[0] >= 1 - np.exp(-1):
            rise = (k + 1) * dt
    for k in range(20_000):
        physics.step(np.zeros(4), dt)
        if fall is None and physics.state.activation[0] <= np.exp(-1):
            fall = (k + 1) * dt
    assert rise is not None and fall is not None
    assert rise < fall / 3


def test_yaw_follows_the_sum_and_pitch_the_difference_of_the_pairs() -> None:
    limb = SimulatedLimb(quiet(command_delay_s=0.0, sensor_delay_s=0.0))
    limb.send(0.0, np.array([0.5, 0.5]))
    limb.advance(10.0)
    yaw, pitch = limb.true_angles_deg
    assert yaw > 10 and abs(pitch) < 1e-6


def test_readings_are_quantised_to_a_32nd_of_a_degree() -> None:
    limb = SimulatedLimb(LimbParams(), seed=3)
    limb.send(0.0, np.array([0.4, -0.2]))
    values = []
    for k in range(1, 300):
        limb.advance(k * 0.01)
        m = limb.latest()
        values += [m.yaw_deg, m.pitch_deg]
    counts = np.array(values) * 32
    np.testing.assert_array_equal(counts, np.round(counts))
    assert len(set(values)) > 50


def trace(seed: int) -> list[float]:
    limb = SimulatedLimb(LimbParams(), seed=seed)
    limb.send(0.0, np.array([0.3, 0.1]))
    out = []
    for k in range(1, 200):
        limb.advance(k * 0.01)
        out.append(limb.latest().yaw_deg)
    return out


def test_noise_is_seeded() -> None:
    assert trace(1) == trace(1)
    assert trace(1) != trace(2)


def test_command_and_sensor_delays() -> None:
    limb = SimulatedLimb(quiet(command_delay_s=0.1, sensor_delay_s=0.05))
    limb.send(0.0, np.array([1.0, 0.0]))
    limb.advance(0.099)
    assert np.all(limb.true_angles_deg == 0.0), "the command must not act before its delay"
    limb.advance(0.2)
    assert limb.true_angles_deg[0] > 0
    # The host sees a sample only 0.05 s after it was taken.
    limb.advance(0.3)
    m = limb.latest()
    assert m.time_s == pytest.approx(0.25)


def test_sensor_rate() -> None:
    limb = SimulatedLimb(
        with_overrides(LimbParams(), sensor={"rate_hz": 20.0}, link={"sensor_delay_s": 0.0})
    )
    first = limb.latest().sequence
    limb.advance(2.0)
    assert limb.latest().sequence - first == 40


def test_parameter_files_round_trip(tmp_path: Path) -> None:
    params = with_overrides(LimbParams(), actuators={"cooling_time_s": 4.5})
    path = tmp_path / "plant.json"
    params.save(path)
    loaded = LimbParams.load(path)
    assert loaded.actuators.cooling_time_s == 4.5
    assert loaded.to_dict() | {"source": ""} == params.to_dict() | {"source": ""}


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "JSON object"),
        ('{"actuators": {"heating_time_s": "fast"}}', "must be a number"),
        ('{"actuators": {"warp_factor": 9}}', "unknown plant parameter actuators.warp_factor"),
        ('{"sensor": {"rate_hz": -1}}', "must be positive"),
        ('{"bend": {"gain_deg": [[1, 2]]}}', "list of 2"),
    ],
)
def test_bad_parameter_files_name_the_problem(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "plant.json"
    path.write_text(content)
    with pytest.raises(InputFileError, match=message) as info:
        LimbParams.load(path)
    assert str(path) in str(info.value)


def test_missing_parameter_file(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="no such plant file"):
        LimbParams.load(tmp_path / "nope.json")


def test_every_parameter_has_a_unit_and_a_reason() -> None:
    rows = LimbParams().describe()
    assert len(rows) >= 8
    for name, _, unit, why in rows:
        assert unit and why, name
    json.dumps(LimbParams().to_dict())
