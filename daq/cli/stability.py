"""``daq stability``: the paper's robust-stability test for svd-hanus, computed exactly."""

from __future__ import annotations

import json
import logging
import math
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.cli.choices import Discretisation, PIForm, PlantAxes, PlantUnits, StabilityFormat
from daq.core.errors import AnalysisError, ConfigError

if TYPE_CHECKING:
    from controllers import ControllerSettings
    from controllers.stability import Analysis, GainLimit, UncertaintyWeight

log = logging.getLogger(__name__)

BOUNDARY = 1e-3
"""|β − 1| below this is reported as on the boundary, neither proven nor disproven."""


def stability(
    kp: Annotated[float, typer.Option(help="Proportional gain K_P (> 0).")] = 2.0,
    ki: Annotated[float, typer.Option(help="Integral gain K_I (>= 0).")] = 1.5,
    pi_form: Annotated[
        PIForm, typer.Option(help="standard: K_P(1 + K_I/s), the paper's; parallel: K_P + K_I/s.")
    ] = PIForm.STANDARD,
    plant_units: Annotated[
        PlantUnits,
        typer.Option(help="Units of the inverted gain matrix: si or lab-mm (β ignores G)."),
    ] = PlantUnits.SI,
    plant_axes: Annotated[
        PlantAxes, typer.Option(help="Axes of the inverted gain matrix (β ignores G).")
    ] = PlantAxes.LAB,
    rate: Annotated[float, typer.Option(help="Loop rate for --discrete, Hz.")] = 100.0,
    discretisation: Annotated[
        Discretisation, typer.Option(help="c2d method for --discrete.")
    ] = Discretisation.TUSTIN,
    dyn: Annotated[
        str | None,
        typer.Option(
            help="Add input uncertainty w(s) = (TAU·s + R0)/((TAU/RINF)·s + 1): R0,RINF,TAU "
            "(the paper's: 0.1,1.5,0.1).",
            metavar="R0,RINF,TAU",
        ),
    ] = None,
    limit: Annotated[
        bool, typer.Option("--limit", help="Also find the largest K_P that passes.")
    ] = False,
    kp_max: Annotated[float, typer.Option(help="Upper end of the --limit search.")] = 100.0,
    discrete: Annotated[
        bool,
        typer.Option(
            "--discrete", help="Also analyse the sampled loop, with and without a one-tick delay."
        ),
    ] = False,
    fmt: Annotated[
        StabilityFormat, typer.Option("--format", "-f", help="How to print the result.")
    ] = StabilityFormat.TABLE,
) -> None:
    """β = inf_W ‖W·M·W⁻¹‖∞ for svd-hanus with saturation (and unmodelled dynamics): < 1 passes.

    Example: daq stability --kp 2 --ki 1.5 --dyn 0.1,1.5,0.1 --limit
    """
    if not math.isfinite(kp) or kp <= 0:
        raise ConfigError(
            f"--kp must be a positive number (Hanus conditioning inverts it), got {kp:g}"
        )
    if not math.isfinite(kp_max) or kp_max <= 0.01:
        raise ConfigError(f"--kp-max must be a number above 0.01, got {kp_max:g}")
    if limit and kp > kp_max:
        log.warning("--kp %g is above --kp-max %g: the limit search does not reach it", kp, kp_max)
    settings = _settings(
        kp, ki, pi_form.value, plant_units.value, plant_axes.value, rate, discretisation.value
    )
    weight = _weight(dyn)
    timings = ("continuous", "discrete", "discrete+delay") if discrete else ("continuous",)
    results = [_run(settings, weight, timing, limit, kp_max) for timing in timings]
    if fmt == "json":
        print(json.dumps(_as_json(settings, weight, results)))
    else:
        print("\n".join(_table(settings, weight, results)))


Result = tuple["Analysis", "GainLimit | None"]


def _settings(
    kp: float,
    ki: float,
    pi_form: str,
    plant_units: str,
    plant_axes: str,
    rate: float,
    discretisation: str,
) -> ControllerSettings:
    from controllers import ControllerSettings, PlantModel

    if plant_units == "identified":
        raise ConfigError("daq stability takes --plant-units si or lab-mm (β does not depend on G)")
    try:
        plant = PlantModel(units=plant_units, axes=plant_axes)  # type: ignore[arg-type]
        return ControllerSettings(
            kp=kp,
            ki=ki,
            pi_form=pi_form,  # type: ignore[arg-type]
            rate_hz=rate,
            discretisation=discretisation,  # type: ignore[arg-type]
            plant=plant,
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _weight(dyn: str | None) -> UncertaintyWeight | None:
    from controllers.stability import UncertaintyWeight

    if dyn is None:
        return None
    problem = (
        f"--dyn takes three positive numbers R0,RINF,TAU (the paper's: 0.1,1.5,0.1), got {dyn!r}"
    )
    parts = dyn.split(",")
    try:
        numbers = [float(part) for part in parts]
    except ValueError:
        raise ConfigError(problem) from None
    if len(numbers) != 3:
        raise ConfigError(problem)
    try:
        return UncertaintyWeight(*numbers)
    except ValueError:
        raise ConfigError(problem) from None


def _run(
    settings: ControllerSettings,
    weight: UncertaintyWeight | None,
    timing: str,
    limit: bool,
    kp_max: float,
) -> Result:
    from controllers.stability import StabilityAnalysisError, analyse, kp_limit

    try:
        analysis = analyse(settings, weight, timing)  # type: ignore[arg-type]
        found = kp_limit(settings, weight, timing, kp_max=kp_max) if limit else None  # type: ignore[arg-type]
    except StabilityAnalysisError as exc:
        raise AnalysisError(f"stability analysis ({timing}) failed: {exc}") from None
    except (ValueError, ArithmeticError) as exc:
        # Gains or weights so extreme the loop cannot even be built (say K_P = 1e-300).
        raise ConfigError(f"these settings cannot be analysed: {exc}") from None
    return analysis, found


def verdict(analysis: Analysis) -> str:
    if not analysis.m_stable or analysis.beta is None:
        return "fails: M is not stable"
    if analysis.stable:
        return "passes (β < 1)"
    if abs(analysis.beta - 1.0) < BOUNDARY:
        return "on the boundary (β = 1): not proven stable"
    return "fails (β > 1)"


def _limit_text(found: GainLimit) -> str:
    if found.finding == "limit" and found.kp_limit is not None:
        # Rounded down, never to the nearest: the K_P shown passes, and a limit just below
        # a K_P found not to pass (1.999998 under 2) does not show as that K_P.
        text = f"{math.floor(found.kp_limit * 1e4) / 1e4:.4f}"
        if found.passes_again_at is not None:
            text += f" (passes again at K_P = {found.passes_again_at:.3g}: not an interval)"
        return text
    searched = f"K_P {found.kp_min:g} to {found.kp_max:g} (--kp-max)"
    if found.finding == "passes-everywhere":
        beta = (
            "" if found.beta_at_kp_max is None else f" (β = {found.beta_at_kp_max:.4f} at the top)"
        )
        return (
            f"no limit found: β < 1 at every K_P searched, {searched}{beta}; "
            f"a limit, if there is one, lies above {found.kp_max:g}"
        )
    return f"none: fails at every K_P searched, {searched}"


def _label(timing: str, rate_hz: float) -> str:
    if timing == "continuous":
        return "continuous"
    if timing == "discrete":
        return f"sampled {rate_hz:g} Hz, no delay"
    return f"sampled {rate_hz:g} Hz, 1-tick delay"


def _number(value: float | None, digits: int = 4) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _table(
    settings: ControllerSettings, weight: UncertaintyWeight | None, results: list[Result]
) -> list[str]:
    from controllers.stability import PAPER_PRINTED

    law = "K_P(1 + K_I/s)" if settings.pi_form == "standard" else "K_P + K_I/s"
    lines = [
        "Robust stability of svd-hanus (Campo–Morari; saturation as a sector-[0, 1] cone about ½)",
        f"  K_P {settings.kp:g}, K_I {settings.ki:g}, l(s) = {law}; "
        f"plant {settings.plant.units}/{settings.plant.axes} (β does not depend on it)",
        "  Δ: saturation (W full)"
        + (
            ""
            if weight is None
            else f" + input dynamics w(s) = ({weight.tau:g}s + {weight.r0:g})/"
            f"({weight.tau / weight.r_inf:.4g}s + 1) (W diagonal)"
        ),
        "",
        f"  {'analysis':<30} {'M stable':<9} {'β':>7}  {'‖w·T_I‖∞':>8}  verdict",
    ]
    for analysis, _ in results:
        lines.append(
            f"  {_label(analysis.timing, settings.rate_hz):<30} "
            f"{'yes' if analysis.m_stable else 'no':<9} {_number(analysis.beta):>7}  "
            f"{_number(analysis.weighted_ti):>8}  {verdict(analysis)}"
        )
    limits = [(analysis, found) for analysis, found in results if found is not None]
    if limits:
        lines.append("  largest K_P that passes (K_I and the rest fixed):")
    for analysis, found in limits:
        lines.append(f"    {_label(analysis.timing, settings.rate_hz)}: {_limit_text(found)}")
    first = results[0][0]
    if first.scaling is not None:
        lines.append("  scaling W found (continuous; blocks saturation, dynamics):")
        lines += ["    " + " ".join(f"{v:7.4f}" for v in row) for row in first.scaling]
    sat, dyn = PAPER_PRINTED["saturation_only"], PAPER_PRINTED["with_dynamics"]
    lines += [
        "",
        f"  The paper's printed numbers (Section IV, K_I {PAPER_PRINTED['ki']:g}), "
        "not reproduced here:",
        f"    saturation only: K_P limit {sat['kp_limit']:.1f}",
        f"    with w(s), r0 {dyn['r0']:g}, r∞ {dyn['r_inf']:g}, τ {dyn['tau']:g}: "
        f"β = {dyn['beta_at_kp_2']:g} at K_P 2, K_P limit {dyn['kp_limit']:.1f}",
        "    why they differ: docs/stability.md",
    ]
    return lines


def _as_json(
    settings: ControllerSettings, weight: UncertaintyWeight | None, results: list[Result]
) -> dict[str, Any]:
    from controllers.stability import PAPER_PRINTED

    def entry(result: Result) -> dict[str, Any]:
        analysis, found = result
        return {
            **analysis.describe(),
            "verdict": verdict(analysis),
            "kp_limit": None if found is None else found.kp_limit,
            "limit_search": None if found is None else found.describe(),
        }

    continuous, *sampled = (entry(result) for result in results)
    out: dict[str, Any] = {
        **continuous,
        "settings": settings.describe(),
        "weight": None if weight is None else weight.describe(),
    }
    if sampled:
        out["discrete"] = sampled
    out["paper_printed"] = PAPER_PRINTED
    return out
