"""One trial: its spec, how it is built and run, replayed, imported and checked.

A :class:`TrialSpec` names every piece of a trial; :func:`run_trial` builds each piece once
and runs the timing loop; :func:`prepare` and :func:`execute` (the runner) add the output
path, the report row and the warnings that ``daq run`` prints.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.core.exports import lazy_exports

if TYPE_CHECKING:
    from daq.trial.golden import check as check
    from daq.trial.golden import golden_specs as golden_specs
    from daq.trial.golden import update as update
    from daq.trial.importer import ImportRequest as ImportRequest
    from daq.trial.importer import import_log as import_log
    from daq.trial.plugins import build_controller as build_controller
    from daq.trial.plugins import inventory as inventory
    from daq.trial.replay import compare_commands as compare_commands
    from daq.trial.replay import replay_spec as replay_spec
    from daq.trial.runner import RunReport as RunReport
    from daq.trial.runner import execute as execute
    from daq.trial.runner import prepare as prepare
    from daq.trial.spec import TrialResult as TrialResult
    from daq.trial.spec import TrialSpec as TrialSpec
    from daq.trial.spec import run_trial as run_trial

_EXPORTS = {
    "TrialSpec": "spec",
    "TrialResult": "spec",
    "run_trial": "spec",
    "RunReport": "runner",
    "prepare": "runner",
    "execute": "runner",
    "replay_spec": "replay",
    "compare_commands": "replay",
    "ImportRequest": "importer",
    "import_log": "importer",
    "golden_specs": "golden",
    "check": "golden",
    "update": "golden",
    "build_controller": "plugins",
    "inventory": "plugins",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # Imported on first use, so that importing one module of the package stays cheap.
    return lazy_exports(__name__, _EXPORTS, name)
