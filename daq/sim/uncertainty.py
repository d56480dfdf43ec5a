"""Plausible limbs: parameter draws from a fit's uncertainty (``daq run --plant-sample N``).

A fit on ~600 open-loop samples and eight closed-loop logs leaves its parameters uncertain.
The fit ships that uncertainty with them (:class:`daq.sim.params.Uncertainty`: means,
standard deviations and correlations of the free parameters, from the Gauss-Newton
covariance s²·(JᵀJ)⁻¹ at the optimum). Sample N is a seeded draw from that Gaussian
(centred on the limb's own values), kept within the fit's physical bounds; a draw that
breaks a physical constraint is drawn again, so every sample is a valid limb. Sample 0 is
the fit itself.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.core.errors import ConfigError
from daq.sim.params import LimbParams, Uncertainty, with_overrides

Array = NDArray[np.float64]
MAX_TRIES = 200
_NAME = re.compile(r"^(?P<group>\w+)\.(?P<name>\w+)(?:\[(?P<index>\d+)\])?$")


def with_values(params: LimbParams, names: Sequence[str], values: Sequence[float]) -> LimbParams:
    """``params`` with the named parameters (``group.name`` or ``group.name[i]``) set."""
    groups: dict[str, dict[str, Any]] = {}
    for name, value in zip(names, values, strict=True):
        match = _NAME.match(name)
        if match is None:
            raise ConfigError(f"plant uncertainty: cannot read parameter name {name!r}")
        group, field, index = match.group("group"), match.group("name"), match.group("index")
        if group == "lab_loop" and field == "log10_model_scale":
            groups.setdefault(group, {})["model_scale"] = float(10.0**value)
            continue
        try:
            current = getattr(getattr(params, group), field)
        except AttributeError:
            raise ConfigError(f"plant uncertainty: unknown parameter {name!r}") from None
        values_of = groups.setdefault(group, {})
        if index is None:
            values_of[field] = float(value)
        else:
            entries = list(values_of.get(field, current))
            entries[int(index)] = float(value)
            values_of[field] = tuple(entries)
    return with_overrides(params, **groups)


def value_of(params: LimbParams, name: str) -> float:
    """The current value of a parameter named as in :func:`with_values`."""
    match = _NAME.match(name)
    if match is None:
        raise ConfigError(f"plant uncertainty: cannot read parameter name {name!r}")
    group, field, index = match.group("group"), match.group("name"), match.group("index")
    if group == "lab_loop" and field == "log10_model_scale":
        return float(np.log10(params.lab_loop.model_scale))
    try:
        value = getattr(getattr(params, group), field)
    except AttributeError:
        raise ConfigError(f"plant uncertainty: unknown parameter {name!r}") from None
    return float(value if index is None else value[int(index)])


def covariance(u: Uncertainty) -> Array:
    std = np.array(u.std)
    corr = np.array(u.correlation) if u.correlation else np.eye(len(std))
    out: Array = corr * np.outer(std, std)
    return out


def bounds() -> dict[str, tuple[float, float]]:
    """Every free parameter's physical bounds, by dotted name."""
    from daq.model import fit

    out = {f.dotted: (f.low, f.high) for f in fit.JOINT}
    low, high = fit.SCALE_BOUNDS
    out["lab_loop.log10_model_scale"] = (float(np.log10(low)), float(np.log10(high)))
    return out


def sample(params: LimbParams, n: int) -> LimbParams:
    """The ``n``-th plausible limb (0 = ``params`` itself), within the fit's bounds."""
    if n < 0:
        raise ConfigError(f"--plant-sample must be >= 0, got {n}")
    if n == 0:
        return params
    u = params.uncertainty
    if not u.names:
        raise ConfigError(
            "this plant file has no uncertainty to draw from (fit it with daq model fit)"
        )
    # Spread around the limb's own values (a plant file may have changed some of them).
    mean = np.array([value_of(params, name) for name in u.names])
    cov = covariance(u)
    # A symmetric square root that tolerates a singular covariance.
    w, v = np.linalg.eigh((cov + cov.T) / 2)
    root = v * np.sqrt(np.clip(w, 0.0, None))
    rng = np.random.default_rng([n, 2024])
    limits = bounds()
    low = np.array([limits.get(name, (-np.inf, np.inf))[0] for name in u.names])
    high = np.array([limits.get(name, (-np.inf, np.inf))[1] for name in u.names])
    for _ in range(MAX_TRIES):
        x = np.clip(mean + root @ rng.standard_normal(len(mean)), low, high)
        try:
            drawn = with_values(params, u.names, x.tolist())
        except ConfigError:
            continue
        return replace(drawn, source=f"{params.source}; plausible limb sample {n}")
    raise ConfigError(f"no valid limb in {MAX_TRIES} draws: the plant's uncertainty is too wide")
