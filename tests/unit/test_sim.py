from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np
import pytest

from daq.core.errors import ConfigError, InputFileError
from daq.sim import model
from daq.sim.faults import STALL_VALUE_DEG, Faults
from daq.sim.limb import LimbPhysics, SimulatedLimb
from daq.sim.params import DEFAULT_PLANT_FILE, LimbParams, with_overrides


def quiet(**link: float) -> LimbParams:
    return with_overrides(LimbParams(), sensor={"noise_deg": 0.0}, link={"jitter_s": 0.0, **link})


def test_heating_is_faster_than_cooling() -> None:
    physics = LimbPhysics(LimbParams())
    dt = 0.001
    rise = fall = None
    for k in range(10_000):
        physics.step(np.array([1.0, 0, 0, 0]), dt)
        if rise is None and physics.state.activation[0] >= 1 - np.exp(-1):
            rise = (k + 1) * dt
    for k in range(60_000):
        physics.step(np.zeros(4), dt)
        if fall is None and physics.state.activation[0] <= np.exp(-1):
            fall = (k + 1) * dt
    assert rise is not None and fall is not None
    assert rise < fall / 3


def test_yaw_follows_the_sum_and_pitch_the_difference_of_the_pairs() -> None:
    even = with_overrides(quiet(command_delay_s=0.0, sensor_delay_s=0.0), actuators={
        "strength": (1.0, 1.0, 1.0, 1.0)
    })  # fmt: skip
    for command, moving, still in (((0.5, 0.5), 0, 1), ((0.5, -0.5), 1, 0)):
        limb = SimulatedLimb(even)
        limb.send(0.0, np.array(command))
        limb.advance(10.0)
        angles = limb.true_angles_deg
        assert angles[moving] > 10 and abs(angles[still]) < 1e-9, (command, angles)
    # The shipped fit: the same directions, unequal coils.
    limb = SimulatedLimb(quiet())
    limb.send(0.0, np.array([0.5, 0.5]))
    limb.advance(10.0)
    yaw, pitch = limb.true_angles_deg
    assert yaw > 10 and abs(pitch) < yaw


def test_driving_both_pairs_gives_less_than_the_sum() -> None:
    def bend(command: tuple[float, float]) -> float:
        limb = SimulatedLimb(quiet())
        limb.send(0.0, np.array(command))
        limb.advance(3.0)
        return float(limb.true_angles_deg[0])

    both, first, second = bend((0.5, 0.5)), bend((0.5, 0.0)), bend((0.0, 0.5))
    assert first > 0 and second > 0
    assert both < 0.9 * (first + second)


def test_the_transformation_has_hysteresis() -> None:
    """Cooling back does not undo the bend at once: the limb stays bent after the heat is off,
    and only returns once the coil is well below its martensite start."""
    physics = LimbPhysics(LimbParams())
    for _ in range(300):
        physics.step([1.0, 0, 0, 0], 0.01)
    peak = physics.state.angles[0]
    temperature = physics.state.temperature[0]
    for _ in range(300):
        physics.step([0.0, 0, 0, 0], 0.01)
    assert physics.state.temperature[0] < 0.7 * temperature
    assert physics.state.angles[0] == pytest.approx(peak, rel=0.05)
    for _ in range(6000):
        physics.step([0.0, 0, 0, 0], 0.01)
    assert abs(physics.state.angles[0]) < 0.05 * peak


def test_an_antagonist_s_pull_cools_a_hot_coil_faster_only_with_antagonist_cooling() -> None:
    """With ``antagonist_cooling`` > 0 a hot coil loses heat faster while its opposite coil
    contracts; resting, with the antagonist cold, it cools exactly as without."""

    def coil_0(faster: float, then: list[float]) -> tuple[float, float]:
        physics = LimbPhysics(
            with_overrides(LimbParams(), actuators={"antagonist_cooling": faster})
        )
        for _ in range(100):
            physics.step([1.0, 0, 0, 0], 0.01)
        for _ in range(150):
            physics.step(then, 0.01)
        return physics.state.temperature[0], physics.state.fraction[0]

    pulled = [0.0, 1.0, 0.0, 0.0]
    assert coil_0(1.0, pulled)[0] < 0.85 * coil_0(0.0, pulled)[0]
    assert coil_0(1.0, pulled)[1] < 0.9 * coil_0(0.0, pulled)[1]
    resting = [0.0, 0.0, 0.0, 0.0]
    assert coil_0(1.0, resting) == coil_0(0.0, resting)


def test_the_thermal_time_scale_runs_heating_and_cooling_that_much_quicker() -> None:
    """``thermal_time_scale`` k is the limb with both thermal time constants times k, to the
    bit, in the simulated limb and in the fitter's simulation; a lab babble run is simulated
    at the unscaled constants."""
    scaled = with_overrides(LimbParams(), actuators={"thermal_time_scale": 0.5})
    a = LimbParams().actuators
    halved = with_overrides(
        LimbParams(),
        actuators={
            "thermal_time_scale": 1.0,
            "heating_time_s": a.heating_time_s * 0.5,
            "cooling_time_s": a.cooling_time_s * 0.5,
        },
    )
    unscaled = with_overrides(LimbParams(), actuators={"thermal_time_scale": 1.0})
    limbs = [LimbPhysics(p) for p in (scaled, halved, unscaled)]
    for k in range(300):
        duties = [1.0, 0, 0, 0] if k < 100 else [0.0, 0.6, 0.3, 0]
        for limb in limbs:
            limb.step(duties, 0.01)
    assert limbs[0].state == limbs[1].state
    assert limbs[0].state.temperature != limbs[2].state.temperature
    rng = np.random.default_rng(4)
    times = np.cumsum(rng.uniform(0.1, 0.4, 100))
    commands = rng.uniform(-1, 1, (100, 2))
    out = np.arange(0.05, 20.0, 0.1)
    quick = model.simulate(scaled, times, commands, out)
    assert np.array_equal(quick, model.simulate(halved, times, commands, out))
    babble = model.simulate(scaled, times, commands, out, babble=True)
    assert np.array_equal(babble, model.simulate(unscaled, times, commands, out))
    assert np.abs(quick - babble).max() > 5


@pytest.mark.parametrize(
    "coupling",
    [{"actuators": {"antagonist_cooling": 1e-300}}],
)
def test_the_coupled_simulation_reduces_to_the_vectorised_one(
    coupling: dict[str, dict[str, float]],
) -> None:
    """A vanishing coupling takes the step-by-step (compiled) path of the fitter's simulation:
    it gives the vectorised path's angles."""
    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.1, 0.4, 200))
    commands = rng.uniform(-1, 1, (200, 2))
    out = np.arange(0.05, 50.0, 0.1)
    plain = model.simulate(LimbParams(), times, commands, out)
    coupled = model.simulate(with_overrides(LimbParams(), **coupling), times, commands, out)
    assert np.abs(plain).max() > 20
    assert np.abs(coupled - plain).max() < 1e-9


def test_heating_rate_sets_the_bend_rate() -> None:
    """Above ~0.2 duty the duty sets how fast the limb bends (FACTS), not just how far:
    over the heating 1 s gives the babble runs' limb (the shipped one runs its thermal time
    constants x ``thermal_time_scale``), before the strongest drive saturates."""
    angles = {}
    steps = round(100 * LimbParams().actuators.thermal_time_scale)
    for duty in (0.2, 0.4, 0.8):
        physics = LimbPhysics(LimbParams())
        for _ in range(steps):
            physics.step([duty, 0, 0, 0], 0.01)
        angles[duty] = physics.state.angles[0]
    assert 0 < angles[0.2] < angles[0.4] / 3 < angles[0.8] / 6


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


def test_link_jitter_delays_within_its_bound_and_keeps_order() -> None:
    params = with_overrides(LimbParams(), link={"sensor_delay_s": 0.02, "jitter_s": 0.03})
    limb = SimulatedLimb(params, seed=5)
    lags, last = [], -1
    for k in range(1, 2000):
        t = k * 0.001
        limb.advance(t)
        m = limb.latest()
        assert m.sequence >= last
        if m.sequence != last:
            lags.append(t - m.time_s)
            last = m.sequence
    lags_arr = np.array(lags[1:])
    assert lags_arr.min() >= 0.02 - 1e-9 and lags_arr.max() <= 0.05 + 0.002
    assert lags_arr.std() > 0.005


def test_sensor_rate() -> None:
    limb = SimulatedLimb(
        with_overrides(
            LimbParams(), sensor={"rate_hz": 20.0}, link={"sensor_delay_s": 0.0, "jitter_s": 0.0}
        )
    )
    first = limb.latest().sequence
    limb.advance(2.0)
    assert limb.latest().sequence - first == 40


def held_readings(params: LimbParams, seconds: float = 3.0) -> np.ndarray:
    limb = SimulatedLimb(params, seed=2)
    limb.send(0.0, np.array([0.3, 0.0]))
    out = []
    for k in range(1, int(seconds * 100)):
        limb.advance(k * 0.01)
        out.append(limb.latest().yaw_deg)
    return np.array(out)


def test_on_board_filter_and_deadzone() -> None:
    noisy = with_overrides(LimbParams(), sensor={"noise_deg": 1.0})
    raw = held_readings(noisy)[:50]  # the limb has not moved yet: noise only
    filtered = held_readings(with_overrides(noisy, sensor={"noise_deg": 1.0, "filter_hz": 5.0}))
    assert filtered[:50].std() < raw.std() / 2
    dead = held_readings(with_overrides(noisy, sensor={"noise_deg": 1.0, "deadzone_deg": 3.0}))
    assert np.all(dead[:50] == 0.0)  # noise never exceeds the deadzone
    assert len(set(dead)) > 1  # the real bend does


@pytest.mark.parametrize("antagonist_cooling", [0.0, 1.0])
def test_the_streaming_limb_matches_the_fitter_s_simulation(antagonist_cooling: float) -> None:
    """The fit and the check simulate with daq.sim.model; the driver with LimbPhysics."""
    params = with_overrides(
        LimbParams(),
        sensor={"noise_deg": 0.0, "resolution_deg": 1e-9},
        link={"jitter_s": 0.0},
        actuators={"antagonist_cooling": antagonist_cooling},
    )
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.1, 0.4, 100))
    commands = rng.uniform(-1, 1, (100, 2))
    limb = SimulatedLimb(params)
    sample_times = np.arange(0.05, 20.0, 0.1)
    seen, k = [], 0
    for t in sample_times:
        while k < len(times) and times[k] <= t:
            limb.advance(times[k])
            limb.send(times[k], commands[k])
            k += 1
        limb.advance(t)
        seen.append(limb.latest().vector())
    error = {
        dt: np.abs(
            np.array(seen) - model.simulate(params, times, commands, sample_times, dt=dt)
        ).max()
        for dt in (0.02, 0.005)
    }
    assert np.abs(np.array(seen)).max() > 20
    # The fitter's fixed step converges on the limb's: first order, a quarter the step
    # about a quarter the error (the shipped limb heats in 0.5 s, hence 0.3-0.4 deg at 20 ms).
    assert error[0.02] < 0.4 and error[0.005] < 0.1
    assert error[0.005] < 0.35 * error[0.02]


def test_identified_gain_matrix_has_the_limb_s_sign_pattern() -> None:
    (yaw1, yaw2), (pitch1, pitch2) = model.identified_gain_matrix(LimbParams())
    assert yaw1 > 0 and yaw2 > 0 and pitch1 > 0 and pitch2 < 0
    # The babble runs alone give pitch gains above yaw's (FACTS: 1.5-2.4x; see
    # test_model_fit); jointly with the closed-loop logs the two come out about equal.
    assert 0.5 < (abs(pitch1) + abs(pitch2)) / (abs(yaw1) + abs(yaw2)) < 2.5


# -- faults -------------------------------------------------------------------------------
def run_limb(faults: Faults, seconds: float = 6.0, seed: int = 0) -> list:  # type: ignore[type-arg]
    limb = SimulatedLimb(LimbParams(), seed=seed, faults=faults)
    limb.send(0.0, np.array([0.5, 0.2]))
    out = []
    for k in range(1, int(seconds * 100)):
        limb.advance(k * 0.01)
        out.append((k * 0.01, limb.latest(), limb.true_angles_deg))
    return out


def test_a_stalled_sensor_ramps_to_its_fault_value_and_freezes() -> None:
    readings = run_limb(Faults(stall_at_s=2.0))
    before = [m for t, m, _ in readings if t < 1.9]
    frozen = [m for t, m, _ in readings if t > 2.5]
    assert len({(m.yaw_deg, m.pitch_deg) for m in before}) > 20
    values = {(m.yaw_deg, m.pitch_deg) for m in frozen}
    assert values == {tuple(round(v * 32) / 32 for v in STALL_VALUE_DEG)}
    assert len({m.sequence for m in frozen}) > 300  # new samples, identical values


def test_dropped_samples_are_seeded_and_leave_gaps() -> None:
    readings = run_limb(Faults(drop_probability=0.3))
    sequences = sorted({m.sequence for _, m, _ in readings})
    gaps = np.diff(sequences)
    assert gaps.max() > 1
    assert 0.2 < 1 - len(sequences) / (sequences[-1] - sequences[0] + 1) < 0.4
    again = run_limb(Faults(drop_probability=0.3))
    assert [m for _, m, _ in readings] == [m for _, m, _ in again]


def test_delay_spikes_hold_the_link() -> None:
    lags = [t - m.time_s for t, m, _ in run_limb(Faults(delay_spike_rate_hz=0.5), seconds=20)]
    assert max(lags) > 0.3
    assert np.median(lags) < 0.05


def test_a_dead_coil_stops_heating() -> None:
    for _, _, angles in run_limb(Faults(dead_coil=0), seconds=3):
        healthy = angles
    limb = SimulatedLimb(LimbParams(), faults=Faults(dead_coil=0))
    limb.send(0.0, np.array([1.0, 0.0]))
    limb.advance(3.0)
    assert np.all(limb.true_angles_deg == 0.0)
    assert limb.physics.state.temperature[0] == 0.0
    assert np.abs(healthy).max() > 1  # the other coil (u2+) still bends it
    late = SimulatedLimb(LimbParams(), faults=Faults(dead_coil=0, dead_coil_at_s=1.0))
    late.send(0.0, np.array([1.0, 0.0]))
    late.advance(1.0)
    warm = late.physics.state.temperature[0]
    late.advance(3.0)
    assert 0 < late.physics.state.temperature[0] < warm


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("melt", "unknown fault"),
        ("stall@soon", "not a number"),
        ("drop=1.5", "probability"),
        ("dead-coil=u3+", "the coil must be one of"),
        ("delay-spike=-1", "rate"),
    ],
)
def test_bad_fault_specs_name_the_problem(spec: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        Faults.parse([spec])


def test_fault_specs_parse() -> None:
    faults = Faults.parse(["stall@12", "drop=0.05", "delay-spike=0.2", "dead-coil=u2-@5"])
    assert faults == Faults(
        stall_at_s=12.0,
        drop_probability=0.05,
        delay_spike_rate_hz=0.2,
        dead_coil=3,
        dead_coil_at_s=5.0,
    )
    assert faults.describe()["dead_coil"] == "u2-"
    assert not Faults.parse(None).any


# -- parameters ---------------------------------------------------------------------------
def test_parameter_files_round_trip(tmp_path: Path) -> None:
    params = with_overrides(LimbParams(), actuators={"cooling_time_s": 4.5})
    path = tmp_path / "plant.json"
    params.save(path)
    loaded = LimbParams.load(path)
    assert loaded.actuators.cooling_time_s == 4.5
    assert loaded.to_dict() | {"source": ""} == params.to_dict() | {"source": ""}


def test_a_plant_file_setting_actuators_but_not_the_thermal_scale_means_its_constants(
    tmp_path: Path,
) -> None:
    """A file written before ``thermal_time_scale`` existed, or by hand, gives the time
    constants the limb runs with: the scale is 1 there, and the shipped one elsewhere."""
    path = tmp_path / "plant.json"
    path.write_text('{"actuators": {"cooling_time_s": 4.0}}')
    by_hand = LimbParams.load(path)
    assert by_hand.actuators.thermal_time_scale == 1.0
    assert LimbPhysics(by_hand)._cooling == 4.0
    path.write_text('{"sensor": {"noise_deg": 0.5}}')
    assert LimbParams.load(path).actuators.thermal_time_scale == (
        LimbParams().actuators.thermal_time_scale
    )
    path.write_text('{"actuators": {"thermal_time_scale": 0.25}}')
    assert LimbParams.load(path).actuators.thermal_time_scale == 0.25


def test_the_defaults_are_the_shipped_parameter_file() -> None:
    shipped = LimbParams.load(DEFAULT_PLANT_FILE)
    assert shipped.to_dict() == LimbParams().to_dict()
    assert "babble" in shipped.source


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "JSON object"),
        ('{"actuators": {"heating_time_s": "fast"}}', "must be a number"),
        ('{"actuators": {"warp_factor": 9}}', "unknown plant parameter actuators.warp_factor"),
        ('{"sensor": {"rate_hz": -1}}', "must be positive"),
        ('{"bend": {"gain_deg": [[1, 2]]}}', "must be a list of 2"),
        ('{"transformation": {"martensite_finish": 0.99}}', "martensite_finish <"),
        ('{"sensor": {"filter_hz": 80}}', "half the sensor rate"),
        ('{"link": {"jitter_s": -0.1}}', "cannot be negative"),
        ('{"actuators": {"antagonist_cooling": -1}}', "antagonist_cooling cannot be negative"),
        ('{"actuators": {"thermal_time_scale": 0}}', "thermal_time_scale must be positive"),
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
    assert len(rows) >= 18
    for name, _, unit, why in rows:
        assert unit and why, name
    json.dumps(LimbParams().to_dict())


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"actuators": {"cooling_time_s": True}}, "actuators.cooling_time_s must be a number"),
        ({"bend": {"gain_deg": [1.0, "a"]}}, r"bend.gain_deg\[1\] must be a number"),
        ({"warp": 1}, "unknown plant parameter warp"),
        ({"sensor": 5}, "plant parameter sensor must be an object"),
        ({"source": 3}, "plant parameter source must be text"),
    ],
)
def test_parameters_convert_strictly_naming_the_bad_field(
    data: dict[str, object], message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        LimbParams.from_dict(data)


def test_parameters_round_trip_and_missing_ones_keep_their_defaults() -> None:
    params = with_overrides(LimbParams(), bend={"lag_s": 0.5})
    assert LimbParams.from_dict(params.to_dict()) == params
    partial = LimbParams.from_dict({"bend": {"lag_s": 1}})
    assert partial.bend.lag_s == 1.0 and isinstance(partial.bend.lag_s, float)
    assert partial.actuators == LimbParams().actuators


def _readings(limb: SimulatedLimb, seconds: float) -> dict[int, tuple[float, float]]:
    """Every sample that reaches the host, by sequence number, advancing 1 ms at a time."""
    seen: dict[int, tuple[float, float]] = {}
    for k in range(1, round(seconds * 1000) + 1):
        limb.advance(k / 1000)
        m = limb.latest()
        seen[m.sequence] = (m.yaw_deg, m.pitch_deg)
    return seen


def test_sensor_noise_does_not_depend_on_the_link_jitter() -> None:
    # At rest the readings are the noise alone (quantised); changing how much jitter the
    # link draws must not change them: each purpose has a random stream of its own.
    noisy = with_overrides(LimbParams(), sensor={"noise_deg": 0.5})
    calm = with_overrides(noisy, link={"jitter_s": 0.0})
    readings = [_readings(SimulatedLimb(params, seed=7), 2.0) for params in (noisy, calm)]
    common = sorted(set(readings[0]) & set(readings[1]))
    assert len(common) > 150
    assert [readings[0][n] for n in common] == [readings[1][n] for n in common]
    assert len({value for value, _ in readings[0].values()}) > 10  # it is noise, not a constant


def test_block_draws_give_the_values_single_draws_would() -> None:
    from daq.sim.limb import DRAW_BLOCK, _Draws

    kinds: tuple[tuple[Literal["normal", "uniform"], str], ...] = (
        ("normal", "standard_normal"),
        ("uniform", "random"),
    )
    for kind, draw in kinds:
        draws = _Draws(5, 2, kind)
        taken = [draws.take() for _ in range(2 * DRAW_BLOCK + 3)]
        rng = np.random.default_rng([5, 2])
        single = [float(getattr(rng, draw)()) for _ in range(2 * DRAW_BLOCK + 3)]
        assert taken == single
