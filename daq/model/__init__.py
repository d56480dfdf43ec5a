"""The simulated limb fitted to the lab's logs and scored on what it was not fitted to.

:func:`fit_model` fits the open-loop babble runs; :func:`leave_one_run_out` scores the fit on
held-out runs; :mod:`daq.model.closedloop` calibrates and validates against closed-loop logs
by re-running their trials (which is why this package sits above :mod:`daq.trial`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.core.exports import lazy_exports

if TYPE_CHECKING:
    from daq.model.closedloop import fit_joint as fit_joint
    from daq.model.closedloop import rerun as rerun
    from daq.model.closedloop import validate_all as validate_all
    from daq.model.fit import calibrate as calibrate
    from daq.model.fit import fit_model as fit_model
    from daq.model.validate import leave_one_run_out as leave_one_run_out

_EXPORTS = {
    "fit_model": "fit",
    "calibrate": "fit",
    "leave_one_run_out": "validate",
    "fit_joint": "closedloop",
    "validate_all": "closedloop",
    "rerun": "closedloop",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # Imported on first use, so that importing one module of the package stays cheap.
    return lazy_exports(__name__, _EXPORTS, name)
