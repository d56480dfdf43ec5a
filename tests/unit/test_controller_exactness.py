"""The controllers' fast paths change no bit: the discretisation is python-control's, the
per-tick step is the textbook state-space form, the saturations are numpy's, and the
uncertainty weight is python-control's realisation."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import (
    DISCRETISATIONS,
    PI_FORMS,
    ControllerSettings,
    DiscretePI,
    PlantModel,
    clip,
    make_controller,
    preserve_direction,
)
from controllers.stability import UncertaintyWeight

PLANTS = [PlantModel(), PlantModel(units="lab-mm"), PlantModel(axes="paper")]


@pytest.mark.parametrize("method", DISCRETISATIONS)
@pytest.mark.parametrize("form", PI_FORMS)
@pytest.mark.parametrize("name", ["svd-hanus", "svd-pi", "diag-pi"])
@pytest.mark.parametrize("rate", [50.0, 100.0, 333.0, 500.0])
def test_discretisation_is_python_controls_bit_for_bit(
    method: str, form: str, name: str, rate: float
) -> None:
    for plant in PLANTS:
        s = ControllerSettings(
            kp=0.7,
            ki=1.3,
            pi_form=form,  # type: ignore[arg-type]
            rate_hz=rate,
            discretisation=method,  # type: ignore[arg-type]
            plant=plant,
        )
        ctrl = make_controller(name, s)
        assert isinstance(ctrl, DiscretePI)
        reference = control.c2d(ctrl.continuous, 1.0 / rate, method=method)
        for ours, theirs in zip(
            (ctrl.a, ctrl.b, ctrl.c, ctrl.d),
            (reference.A, reference.B, reference.C, reference.D),
            strict=True,
        ):
            np.testing.assert_array_equal(ours, np.asarray(theirs, dtype=float))


class Textbook:
    """The state-space PI as it was written before the fast path: all numpy."""

    def __init__(self, ctrl: DiscretePI) -> None:
        self.ctrl = ctrl
        self.state = np.zeros(2)

    def step(self, r: np.ndarray, y: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
        c = self.ctrl
        error = r - y
        unsaturated = c.c @ self.state + c.d @ error
        if c.describe()["saturation"] == "clip":
            proposed = np.clip(unsaturated, -limit, limit)
        else:
            peak = float(np.max(np.abs(unsaturated)))
            proposed = unsaturated if peak <= limit else unsaturated * (limit / peak)
        return unsaturated, proposed

    def update(self, applied: np.ndarray, r: np.ndarray, y: np.ndarray) -> None:
        c = self.ctrl
        error = r - y
        unsaturated = c.c @ self.state + c.d @ error
        state = c.a @ self.state + c.b @ error
        if c.h is not None:
            state += c.h @ (applied - unsaturated)
        self.state = state


@pytest.mark.parametrize("name", ["svd-hanus", "svd-pi", "diag-pi"])
@pytest.mark.parametrize("method", DISCRETISATIONS)
def test_the_fast_step_equals_the_textbook_form_exactly(name: str, method: str) -> None:
    rng = np.random.default_rng(11)
    s = ControllerSettings(kp=2.0, ki=1.5, discretisation=method, input_limit=0.8)  # type: ignore[arg-type]
    fast = make_controller(name, s)
    assert isinstance(fast, DiscretePI)
    slow = Textbook(fast)
    saturated = 0
    for k in range(3000):
        r = rng.normal(scale=60.0, size=2)
        y = rng.normal(scale=60.0, size=2)
        command = fast.compute(r, y)
        unsaturated, proposed = slow.step(r, y, 0.8)
        assert command.unsaturated.tolist() == unsaturated.tolist(), k
        assert command.proposed.tolist() == proposed.tolist(), k
        saturated += not np.array_equal(proposed, unsaturated)
        # Sometimes the safety layer cuts the command further (a new array), sometimes not.
        applied = command.proposed * 0.5 if k % 7 == 0 else command.proposed
        fast.update(applied)
        slow.update(applied, r, y)
        assert fast.state.tolist() == slow.state.tolist(), k
    assert saturated > 300  # the saturated branch was exercised


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.tuples(finite, finite) | st.sampled_from([(np.nan, 0.5), (0.5, np.nan), (-0.0, 0.0)]))
def test_saturations_equal_their_numpy_forms(pair: tuple[float, float]) -> None:
    u = np.array(pair)
    for limit in (1.0, 0.35):
        peak = float(np.max(np.abs(u)))
        expected = u if peak <= limit else u * (limit / peak)
        np.testing.assert_array_equal(preserve_direction(u, limit), expected)
        np.testing.assert_array_equal(clip(u, limit), np.clip(u, -limit, limit))


@pytest.mark.parametrize("weight", [(0.1, 1.5, 0.1), (0.2, 2.0, 0.3), (0.05, 3.0, 1.7)])
@pytest.mark.parametrize("dt", [None, 0.01, 0.002])
def test_the_uncertainty_weight_is_python_controls_realisation(
    weight: tuple[float, float, float], dt: float | None
) -> None:
    r0, r_inf, tau = weight
    ours = UncertaintyWeight(r0, r_inf, tau).realisation(dt)
    theirs = control.ss(control.tf([tau, r0], [tau / r_inf, 1.0]))
    if dt is not None:
        theirs = control.c2d(theirs, dt, method="tustin")
    for mine, reference in zip(
        (ours.a, ours.b, ours.c, ours.d),
        (theirs.A, theirs.B, theirs.C, theirs.D),
        strict=True,
    ):
        np.testing.assert_array_equal(mine, float(np.asarray(reference).item()) * np.eye(2))
