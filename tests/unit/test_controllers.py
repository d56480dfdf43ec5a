from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controllers import (
    CONTROLLERS,
    ControllerSettings,
    DiscretePI,
    PlantModel,
    UnknownControllerError,
    clip,
    make_controller,
    preserve_direction,
)

PLANTS = [PlantModel(), PlantModel(units="lab-mm"), PlantModel(axes="paper")]


def frequency_response(ctrl: DiscretePI, w: float) -> np.ndarray:
    """K(jw) of the continuous design."""
    return np.asarray(control.evalfr(ctrl.continuous, 1j * w))


@pytest.mark.parametrize("plant", PLANTS, ids=["si", "lab-mm", "paper-axes"])
@pytest.mark.parametrize("form", ["standard", "parallel"])
def test_svd_controller_decouples_the_plant(plant: PlantModel, form: str) -> None:
    settings = ControllerSettings(kp=2.0, ki=1.5, pi_form=form, plant=plant)  # type: ignore[arg-type]
    ctrl = make_controller("svd-hanus", settings)
    assert isinstance(ctrl, DiscretePI)
    g = plant.gain_matrix()
    ki = 2.0 * 1.5 if form == "standard" else 1.5
    for w in (0.01, 0.3, 1.0, 10.0, 100.0):
        loop = g @ frequency_response(ctrl, w)
        l_jw = 2.0 + ki / (1j * w)
        np.testing.assert_allclose(loop, l_jw * np.eye(2), atol=1e-9 * abs(l_jw))


def test_diagonal_pi_pairs_without_decoupling() -> None:
    settings = ControllerSettings()
    ctrl = make_controller("diag-pi", settings)
    assert isinstance(ctrl, DiscretePI)
    g = settings.plant.gain_matrix()
    # Only the paired entries are set, each the inverse of its one entry of G ...
    np.testing.assert_allclose(ctrl.mixing, np.diag([1 / g[0, 0], 1 / g[1, 1]]))
    # ... so G·K keeps the coupling the SVD design removes.
    loop = g @ ctrl.mixing
    assert abs(loop[0, 1]) > 0.5


def test_pairing_setting_swaps_inputs() -> None:
    g = PlantModel().gain_matrix()
    ctrl = make_controller("diag-pi", ControllerSettings(pairing=(1, 0)))
    assert isinstance(ctrl, DiscretePI)
    np.testing.assert_allclose(ctrl.mixing, [[0, 1 / g[1, 0]], [1 / g[0, 1], 0]])


finite = st.floats(-50, 50, allow_nan=False)


@given(st.tuples(finite, finite))
def test_direction_preserving_saturation_keeps_direction(pair: tuple[float, float]) -> None:
    u = np.array(pair)
    n = preserve_direction(u)
    assert np.max(np.abs(n)) <= 1.0 + 1e-12
    if np.max(np.abs(u)) <= 1.0:
        np.testing.assert_array_equal(n, u)
    else:
        # parallel, same sense: the cross product vanishes and the dot product is positive
        assert abs(u[0] * n[1] - u[1] * n[0]) <= 1e-9 * np.max(np.abs(u))
        assert float(u @ n) > 0
        assert np.max(np.abs(n)) == pytest.approx(1.0)


def test_per_input_clip_turns_the_command() -> None:
    u = np.array([3.0, 1.0])
    c, n = clip(u), preserve_direction(u)
    assert c[0] / c[1] == pytest.approx(1.0)  # turned from 3:1 to 1:1
    assert n[0] / n[1] == pytest.approx(3.0)


def closed_loop(name: str, targets: list[tuple[float, np.ndarray]], rate: float = 100.0):
    """The controller on a static plant with a 0.3 s first-order lag; returns (t, y, state)."""
    settings = ControllerSettings(kp=2.0, ki=1.5, rate_hz=rate)
    ctrl = make_controller(name, settings)
    g = settings.plant.gain_matrix()
    dt, tau = 1.0 / rate, 0.3
    y = np.zeros(2)
    times, outputs, states = [], [], []
    t = 0.0
    for duration, target in targets:
        for _ in range(round(duration * rate)):
            cmd = ctrl.compute(target, y)
            ctrl.update(cmd.proposed)
            y = y + (g @ cmd.proposed - y) * (dt / tau)
            times.append(t)
            outputs.append(y.copy())
            states.append(np.array(getattr(ctrl, "state", np.zeros(2))))
            t += dt
    return np.array(times), np.array(outputs), np.array(states)


def test_hanus_keeps_the_state_bounded_and_recovers_faster_than_plain_pi() -> None:
    # 20 s pushing for a bend the actuators cannot reach, then a reachable target.
    unreachable, reachable = np.array([60.0, 0.0]), np.array([5.0, 2.0])
    plan = [(20.0, unreachable), (10.0, reachable)]
    results = {name: closed_loop(name, plan) for name in ("svd-hanus", "svd-pi")}

    def state_norm(name: str, t: float) -> float:
        times, _, states = results[name]
        return float(np.linalg.norm(states[np.searchsorted(times, t)]))

    # Plain PI winds up: its integrator keeps growing while saturated.
    assert state_norm("svd-pi", 19.9) > 1.8 * state_norm("svd-pi", 10.0)
    # Hanus does not: the state is the same at 10 s and at 20 s.
    assert state_norm("svd-hanus", 19.9) == pytest.approx(state_norm("svd-hanus", 10.0), rel=1e-3)
    assert state_norm("svd-hanus", 19.9) < 0.1 * state_norm("svd-pi", 19.9)

    def recovery_time(name: str) -> float:
        times, y, _ = results[name]
        after = times >= 20.0
        error = np.max(np.abs(y[after] - reachable), axis=1)
        outside = np.nonzero(error > 0.5)[0]
        return float(times[after][outside[-1]] - 20.0) if len(outside) else 0.0

    hanus, plain = recovery_time("svd-hanus"), recovery_time("svd-pi")
    assert hanus < 3.0
    assert plain > 2 * hanus


@pytest.mark.parametrize("method", ["tustin", "zoh"])
def test_discrete_controller_matches_the_continuous_design_at_a_high_rate(method: str) -> None:
    rate = 2000.0
    settings = ControllerSettings(rate_hz=rate, discretisation=method)  # type: ignore[arg-type]
    ctrl = make_controller("svd-pi", settings)
    assert isinstance(ctrl, DiscretePI)
    t = np.arange(0.0, 4.0, 1.0 / rate)
    error = np.vstack([0.8 * np.sin(2.0 * t), 0.5 * np.cos(3.0 * t) - 0.2])
    continuous = control.forced_response(ctrl.continuous, T=t, U=error).outputs
    discrete = []
    for k in range(len(t)):
        cmd = ctrl.compute(error[:, k], np.zeros(2))
        assert np.array_equal(cmd.proposed, cmd.unsaturated), "test must stay unsaturated"
        ctrl.update(cmd.proposed)
        discrete.append(cmd.unsaturated)
    outputs = np.array(discrete).T
    scale = np.max(np.abs(continuous))
    assert np.max(np.abs(outputs - continuous)) < 2e-3 * scale


def test_pi_forms_differ_in_the_integral_gain_only() -> None:
    standard = ControllerSettings(kp=2.0, ki=1.5, pi_form="standard")
    parallel = ControllerSettings(kp=2.0, ki=1.5, pi_form="parallel")
    assert standard.integral_gain == 3.0
    assert parallel.integral_gain == 1.5
    a = make_controller("svd-pi", standard)
    b = make_controller("svd-pi", parallel)
    assert isinstance(a, DiscretePI) and isinstance(b, DiscretePI)
    np.testing.assert_allclose(a.continuous.D, b.continuous.D)
    np.testing.assert_allclose(a.continuous.B, 2 * b.continuous.B)
    assert a.describe()["pi_law"] == "kp*(1 + ki/s)"


def test_open_loop_inverts_the_model_and_saturates_by_direction() -> None:
    settings = ControllerSettings()
    ctrl = make_controller("open-loop", settings)
    g = settings.plant.gain_matrix()
    small = np.array([5.0, 2.0])
    np.testing.assert_allclose(g @ ctrl.compute(small, np.full(2, 99.0)).proposed, small)
    big = np.array([90.0, -40.0])
    cmd = ctrl.compute(big, np.zeros(2))
    np.testing.assert_allclose(cmd.unsaturated, np.linalg.solve(g, big))
    np.testing.assert_allclose(cmd.proposed, preserve_direction(cmd.unsaturated))


def test_compute_does_not_advance_the_state() -> None:
    ctrl = make_controller("svd-hanus")
    r, y = np.array([1.0, 1.0]), np.zeros(2)
    first = ctrl.compute(r, y)
    second = ctrl.compute(r, y)
    np.testing.assert_array_equal(first.unsaturated, second.unsaturated)
    ctrl.update(second.proposed)
    assert not np.array_equal(ctrl.compute(r, y).unsaturated, first.unsaturated)
    with pytest.raises(RuntimeError):
        make_controller("svd-pi").update(np.zeros(2))


def test_unknown_controller_lists_the_valid_names() -> None:
    with pytest.raises(UnknownControllerError) as info:
        make_controller("pid-deluxe")
    for name in CONTROLLERS:
        assert name in str(info.value)


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        ControllerSettings(rate_hz=0)
    with pytest.raises(ValueError, match="PI form"):
        ControllerSettings(pi_form="series")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="Hanus"):
        make_controller("svd-hanus", ControllerSettings(kp=0.0))
