"""``daq sweep``'s engine side: a plan's points run on any executor into a Parquet table.

A sweep is a grid plan (:mod:`daq.campaign.gridplan`: a base trial over a grid and random
draws of settings), or any schedule, whose runs become its points (:mod:`daq.campaign.plan`).
:func:`run_sweep` runs it through the campaign engine (:mod:`daq.campaign.engine`) on an
executor (:mod:`daq.campaign.executors`: inline, a process pool, Dask) into a
:class:`~daq.campaign.table.TableStore`: each batch of finished rows a Parquet part in
``DIR/parts/`` and ``DIR/manifest.json`` kept up to date, so an interrupted sweep loses
nothing it finished and ``resume=True`` runs only the rest. :func:`load_sweep` reads a
folder back as one DataFrame, with β joined on.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from daq.campaign import engine
from daq.campaign.engine import Progress as Progress
from daq.campaign.executors import DASK_CONFIG as DASK_CONFIG
from daq.campaign.executors import PRELOAD_PLUGIN as PRELOAD_PLUGIN
from daq.campaign.executors import DaskExecutor as DaskExecutor
from daq.campaign.executors import Executor as Executor
from daq.campaign.executors import InlineExecutor as InlineExecutor
from daq.campaign.executors import ProcessExecutor as ProcessExecutor
from daq.campaign.executors import read_security as read_security
from daq.campaign.gridplan import MAX_TRIALS as MAX_TRIALS
from daq.campaign.gridplan import CheckedPoint as CheckedPoint
from daq.campaign.gridplan import SweepPlan as SweepPlan
from daq.campaign.gridplan import _check_axis as _check_axis
from daq.campaign.gridplan import build_spec as build_spec
from daq.campaign.gridplan import check_size as check_size
from daq.campaign.gridplan import checked_points as checked_points
from daq.campaign.gridplan import expand as expand
from daq.campaign.gridplan import parse_plan as parse_plan
from daq.campaign.jobs import ERROR as ERROR
from daq.campaign.jobs import Collector as Collector
from daq.campaign.jobs import StabilityTask as StabilityTask
from daq.campaign.jobs import Task as Task
from daq.campaign.jobs import run_point as run_point
from daq.campaign.jobs import run_spec as run_spec
from daq.campaign.jobs import scratch_folder as scratch_folder
from daq.campaign.jobs import warm_up as warm_up
from daq.campaign.manifest import folder_lock
from daq.campaign.plan import SWEEPS, read_sweep
from daq.campaign.plans import shipped_plans
from daq.campaign.stopping import interrupted_by as interrupted_by
from daq.campaign.table import SweepStore as SweepStore
from daq.campaign.table import SweepSummary as SweepSummary
from daq.campaign.table import TableStore
from daq.campaign.table import is_sweep as is_sweep
from daq.campaign.table import load_sweep as load_sweep
from daq.campaign.trials import Point as Point
from daq.campaign.trials import trial_fields as trial_fields
from daq.core.errors import ConfigError


def builtin_sweeps() -> dict[str, str]:
    """Shipped sweep plans by name, with their first comment line as a summary."""
    return shipped_plans(SWEEPS)


def load_plan(name_or_path: str, *, check: bool = True, max_trials: int = MAX_TRIALS) -> SweepPlan:
    """A plan from a ``.toml`` file (a grid plan, or a schedule's list) or a shipped one by
    name, every point checked (unless not ``check``: see
    :func:`~daq.campaign.gridplan.parse_plan`)."""
    return read_sweep(name_or_path, check=check, max_trials=max_trials)


def run_sweep(
    plan: SweepPlan,
    out: Path,
    executor: Executor,
    *,
    resume: bool = False,
    keep_recordings: bool = False,
    batch_rows: int = 256,
    flush_s: float = 10.0,
    on_progress: Callable[[Progress], None] | None = None,
) -> SweepSummary:
    """Run every point of ``plan`` not yet in ``out`` and write the rows as they come.

    Rows are written in batches (every ``batch_rows`` rows or ``flush_s`` seconds, and on
    any exit). A Ctrl-C, SIGTERM or SIGHUP (or a ``KeyboardInterrupt``, ``NAME`` its
    argument for a signal's) writes every finished row, stops the rest and raises
    :class:`~daq.core.errors.InterruptedByUserError` (exit 130, 143 for SIGTERM, 129 for
    SIGHUP). The folder is locked for the run: a second sweep, or a second ``--resume``, on
    it is a :class:`~daq.core.errors.FolderInUseError` and touches nothing.
    """
    plan = _checked(plan)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a folder")
    with folder_lock(out, "a sweep"):
        progress = Progress(total=plan.size)
        store = TableStore(plan, out, progress, batch_rows=batch_rows, flush_s=flush_s)
        work = store.open(executor, resume=resume, keep_recordings=keep_recordings)
        store.warm(executor, work)
        engine.run(work, store, executor, progress, on_progress=on_progress)
        return store.summary()


def _checked(plan: SweepPlan) -> SweepPlan:
    from dataclasses import replace

    return plan if plan.trials is not None else replace(plan, trials=checked_points(plan))
