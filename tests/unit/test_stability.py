"""Robust stability (paper, Section IV): the LMI β against independent computations."""

from __future__ import annotations

import json
from dataclasses import replace

import control
import numpy as np
import pytest
from scipy.optimize import minimize

from controllers import ControllerSettings, PlantModel
from controllers.stability import (
    UncertaintyWeight,
    analyse,
    closed_loop,
    kp_limit,
    passes_at,
    saturation_loop,
    saturation_only_closed_form,
    weighted_input_sensitivity_norm,
)
from controllers.stability_lmi import Realisation, peak_gain
from controllers.stability_paper import (
    circle_margin,
    negated,
    printed_lmi_matrix,
    solve_printed_lmi,
)
from tests.support import assert_one_clear_line

PAPER_WEIGHT = UncertaintyWeight(r0=0.1, r_inf=1.5, tau=0.1)


def response_by_python_control(m: Realisation, omega: np.ndarray) -> np.ndarray:
    """M(jω) (or M(e^{jωT})) evaluated by python-control, not by our own code."""
    system = control.ss(m.a, m.b, m.c, m.d, m.dt if m.dt is not None else 0)
    points = np.exp(1j * omega * m.dt) if m.dt is not None else 1j * omega
    return np.moveaxis(np.asarray(system(points)), -1, 0)


def sweep_optimised_beta(m: Realisation) -> float:
    """min over W (full 2×2 for saturation, diagonal for dynamics) of the peak of
    σ̄(W·M·W⁻¹) on a frequency grid, by Nelder–Mead: no LMI anywhere."""
    omega = np.concatenate([[0.0], np.logspace(-3, np.log10(np.pi / m.dt) if m.dt else 4, 500)])
    response = response_by_python_control(m, omega)

    def peak(params: np.ndarray) -> float:
        scaling = np.zeros((4, 4))
        scaling[:2, :2] = params[:4].reshape(2, 2)
        scaling[2, 2], scaling[3, 3] = np.exp(params[4:])
        if abs(np.linalg.det(scaling[:2, :2])) < 1e-6:
            return np.inf
        scaled = scaling @ response @ np.linalg.inv(scaling)
        return float(np.linalg.svd(scaled, compute_uv=False)[:, 0].max())

    starts = [np.array([1.0, 0, 0, 1, 0, 0]), np.array([2.0, 0.3, -0.2, 0.7, 1.0, -1.0])]
    options = {"xatol": 1e-7, "fatol": 1e-9, "maxfev": 2500, "adaptive": True}
    # scipy has no type hints: each result's ``fun`` is a float.
    return float(min(minimize(peak, s, method="Nelder-Mead", options=options).fun for s in starts))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kp", "timing"), [(0.5, "continuous"), (3.0, "continuous"), (0.5, "discrete+delay")]
)
def test_lmi_beta_agrees_with_a_frequency_sweep_over_an_optimised_scaling(
    kp: float, timing: str
) -> None:
    settings = ControllerSettings(kp=kp, ki=1.5)
    m = closed_loop(settings, PAPER_WEIGHT, timing)  # type: ignore[arg-type]
    analysis = analyse(settings, PAPER_WEIGHT, timing)  # type: ignore[arg-type]
    assert analysis.beta is not None and analysis.scaling is not None
    assert abs(analysis.beta - sweep_optimised_beta(m)) < 1e-3
    # The W the LMI returns achieves its β (it is a certificate, not just a number).
    dense = m.default_frequencies(4000)
    assert peak_gain(m, dense, analysis.scaling) <= analysis.beta * (1 + 1e-6)
    # The scaling keeps Δ's structure: no coupling between the blocks, dynamics diagonal.
    assert np.all(analysis.scaling[:2, 2:] == 0) and np.all(analysis.scaling[2:, :2] == 0)
    assert analysis.scaling[2, 3] == 0 and analysis.scaling[3, 2] == 0


@pytest.mark.parametrize("kp", [0.1, 0.5, 1.0, 2.0, 5.0, 20.0])
@pytest.mark.parametrize(("pi_form", "ki"), [("standard", 1.5), ("parallel", 0.4)])
def test_saturation_only_beta_is_the_closed_form(kp: float, pi_form: str, ki: float) -> None:
    analysis = analyse(ControllerSettings(kp=kp, ki=ki, pi_form=pi_form))  # type: ignore[arg-type]
    assert analysis.beta is not None
    assert abs(analysis.beta - max(abs(1 - kp) / (1 + kp), kp / (2 + kp))) < 1e-4
    assert analysis.stable


def test_without_integral_action_beta_is_the_high_frequency_gain() -> None:
    # K_I = 0 leaves M = −K_P/(2 + K_P), static: the DC term of the closed form is gone.
    kp = 0.3
    analysis = analyse(ControllerSettings(kp=kp, ki=0.0))
    assert analysis.beta is not None
    assert abs(analysis.beta - kp / (2 + kp)) < 1e-5
    assert saturation_only_closed_form(kp) - analysis.beta > 0.3


def test_the_paper_weight_puts_the_boundary_at_kp_2() -> None:
    base = ControllerSettings(kp=2.0, ki=1.5)
    at_two = analyse(base, PAPER_WEIGHT)
    assert at_two.beta is not None and abs(at_two.beta - 1.0) < 1e-3
    assert passes_at(replace(base, kp=1.9), PAPER_WEIGHT)
    assert not passes_at(replace(base, kp=2.1), PAPER_WEIGHT)
    found = kp_limit(base, PAPER_WEIGHT)
    assert found.finding == "limit" and found.kp_limit is not None
    assert abs(found.kp_limit - 2.0) < 1e-3


@pytest.mark.parametrize("kp", [2.0, 3.0])
def test_classical_check_is_the_high_frequency_limit_of_w_ti(kp: float) -> None:
    # |w·T_I| → r∞·K_P/(1 + K_P), and for these gains that is its peak.
    value = weighted_input_sensitivity_norm(ControllerSettings(kp=kp, ki=1.5), PAPER_WEIGHT)
    assert value is not None and abs(value - 1.5 * kp / (1 + kp)) < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("timing", ["continuous", "discrete+delay"])
def test_beta_does_not_change_with_the_plant_gain_matrix(timing: str) -> None:
    plants = [
        PlantModel(),
        PlantModel(axes="paper"),
        PlantModel(units="lab-mm"),
        PlantModel(units="identified", matrix_deg=((30.0, 1.0), (-2.0, 0.5))),
    ]
    settings = [ControllerSettings(kp=0.5, ki=1.5, plant=plant) for plant in plants]
    omega = np.logspace(-2, 2, 50)
    responses = [
        response_by_python_control(closed_loop(s, PAPER_WEIGHT, timing), omega)  # type: ignore[arg-type]
        for s in settings
    ]
    for response in responses[1:]:
        assert np.allclose(response, responses[0], rtol=1e-9, atol=1e-12)
    betas = [analyse(s, PAPER_WEIGHT, timing).beta for s in settings]  # type: ignore[arg-type]
    assert all(b is not None and abs(b - betas[0]) < 1e-6 for b in betas)  # type: ignore[operator]


@pytest.mark.parametrize("kp", [2.0, 3.0])
def test_sampled_loop_beta_is_set_at_the_nyquist_frequency(kp: float) -> None:
    # Tustin at rate 1/T: D_d = K_P(1 + K_I·T/2), and at z = −1 the Hanus-conditioned loop
    # gives M0 = −K_P(1 + K_I·T/2) − K_I·T/2; M = M0/(2 − M0) peaks there for K_P ≥ 1.
    ki, dt = 1.5, 0.01
    m0 = -kp * (1 + ki * dt / 2) - ki * dt / 2
    analysis = analyse(ControllerSettings(kp=kp, ki=ki, rate_hz=1 / dt), timing="discrete")
    assert analysis.beta is not None and abs(analysis.beta - abs(m0) / (2 - m0)) < 1e-4


@pytest.mark.parametrize("rate_hz", [100.0, 20.0])
def test_a_one_tick_delay_caps_kp_at_one_whatever_the_rate(rate_hz: float) -> None:
    # With the delay, M0(−1) = K_P(1 + K_I·T/2) − K_I·T/2, and β < 1 needs M0 < 1: K_P < 1.
    found = kp_limit(ControllerSettings(ki=1.5, rate_hz=rate_hz), timing="discrete+delay")
    assert found.kp_limit is not None and abs(found.kp_limit - 1.0) < 1e-3


def test_saturation_alone_has_no_finite_limit() -> None:
    found = kp_limit(ControllerSettings(ki=1.5), kp_max=50.0)
    assert found.finding == "passes-everywhere" and found.kp_limit is None
    assert found.beta_at_kp_max is not None
    assert abs(found.beta_at_kp_max - 50 / 52) < 1e-4


@pytest.mark.parametrize("kp", [0.5, 2.0, 3.0, 10.0])
def test_the_printed_lmi_is_a_circle_criterion_test_with_no_beta(kp: float) -> None:
    loop = negated(saturation_loop(ControllerSettings(kp=kp, ki=1.5)))
    solution = solve_printed_lmi(loop)
    # Feasible at every gain, beyond the printed limit of 2.0 too.
    assert solution.feasible
    # KYP: δ is the frequency-domain circle margin min λ(W(I + H) + (I + H)*W).
    margin = circle_margin(loop, solution.w, loop.default_frequencies())
    assert abs(margin - solution.delta) < 1e-6 * max(1.0, solution.delta)
    # Homogeneous: ten times a solution is a solution, so nothing fixes W's size...
    scaled = solution.scaled(10.0)
    assert (
        np.linalg.eigvalsh(printed_lmi_matrix(loop, scaled.q, scaled.w, scaled.delta)).max() < 1e-6
    )
    # ...nor its shape: a lopsided W is feasible as well.
    assert solve_printed_lmi(loop, fixed_w=np.diag([0.1, 0.9])).feasible


# -- the command ------------------------------------------------------------------------------


def test_done_when_with_the_paper_weight(cli) -> None:
    result = cli(
        "stability",
        "--kp",
        "2",
        "--ki",
        "1.5",
        "--dyn",
        "0.1,1.5,0.1",
        "--limit",
        "--format",
        "json",
    )
    assert result.code == 0, result.err
    out = json.loads(result.out)
    assert abs(out["beta"] - 1.0) < 1e-3
    assert abs(out["kp_limit"] - 2.0) < 1e-3
    assert out["weight"] == {"r0": 0.1, "r_inf": 1.5, "tau": 0.1}
    assert out["paper_printed"]["with_dynamics"]["beta_at_kp_2"] == 4.7793


def test_done_when_saturation_only_finds_no_limit(cli) -> None:
    result = cli("stability", "--kp", "2", "--ki", "1.5", "--limit", "--format", "json")
    assert result.code == 0, result.err
    out = json.loads(result.out)
    assert abs(out["beta"] - 0.5) < 1e-3 and out["stable"] is True
    assert out["kp_limit"] is None
    assert out["limit_search"]["finding"] == "passes-everywhere"
    table = cli("stability", "--kp", "2", "--ki", "1.5", "--limit")
    assert table.code == 0, table.err
    assert "no limit found" in table.out and "K_P 0.01 to 100" in table.out
    assert "passes (β < 1)" in table.out
    assert "paper's printed numbers" in table.out and "4.7793" in table.out


def test_discrete_adds_the_sampled_loop_with_and_without_delay(cli) -> None:
    result = cli("stability", "--kp", "2", "--discrete", "--format", "json")
    assert result.code == 0, result.err
    out = json.loads(result.out)
    no_delay, delayed = out["discrete"]
    assert (no_delay["timing"], delayed["timing"]) == ("discrete", "discrete+delay")
    assert no_delay["stable"] and abs(no_delay["beta"] - out["beta"]) < 0.01
    # K_P = 2 with a one-tick delay: above the K_P < 1 cap, M itself is unstable.
    assert delayed["m_stable"] is False and delayed["beta"] is None and not delayed["stable"]


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--dyn", "0.1,abc"], "--dyn takes three positive numbers"),
        (["--dyn", "0.1,1.5"], "--dyn takes three positive numbers"),
        (["--dyn", "0,1.5,0.1"], "--dyn takes three positive numbers"),
        (["--kp", "-1"], "--kp must be a positive number"),
    ],
)
def test_bad_input_is_one_clear_line(cli, args: list[str], fragment: str) -> None:
    assert_one_clear_line(cli("stability", *args), fragment)


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--format", "xml"], ["xml", "table", "json"]),
        (["--pi-form", "serial"], ["serial", "standard", "parallel"]),
    ],
)
def test_a_choice_not_offered_is_a_usage_error(cli, args: list[str], fragments: list[str]) -> None:
    result = cli("stability", *args)
    assert result.code == 2 and result.err.count("\n") == 1, result.err
    for fragment in fragments:
        assert fragment in result.err


def test_a_short_limit_search_says_what_it_searched(cli) -> None:
    # K_P up to 0.1 all pass, which says nothing about larger gains.
    result = cli("stability", "--limit", "--kp-max", "0.1")
    assert result.code == 0, result.err
    line = next(line for line in result.out.splitlines() if "continuous:" in line)
    assert "no finite limit" not in line
    assert "no limit found" in line and "K_P 0.01 to 0.1 (--kp-max)" in line
    assert "above 0.1" in line
    assert "--kp 2 is above --kp-max 0.1" in result.err
