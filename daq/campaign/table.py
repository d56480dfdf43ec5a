"""A sweep's folder: a Parquet table of rows, a manifest, resume.

``DIR/manifest.json`` says what the sweep is (the plan, its digest, its axes) and how each
run of it went; ``DIR/parts/*.parquet`` hold the rows, a part per batch of finished rows,
each written whole (to a temporary file, then renamed), so an interrupted sweep loses
nothing it finished and a resumed one runs only the points without a row (a point whose
trial could not be run is run again; one a stop signal interrupted keeps no row).
``DIR/recordings/`` keeps the trials' recordings when asked.

:class:`SweepStore` is the folder; :class:`TableStore` is what the engine
(:mod:`daq.campaign.engine`) writes a sweep through, as a schedule writes its campaign
through :class:`~daq.campaign.store.RecordingStore`. :func:`load_sweep` reads a folder back.
"""

from __future__ import annotations

import datetime as dt
import importlib
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from daq.campaign import jobs
from daq.campaign.engine import Progress, Recorded
from daq.campaign.executors import Executor
from daq.campaign.gridplan import SweepPlan, grid_columns
from daq.campaign.jobs import ERROR, PointBatch, StabilityTask, Task, controller_key
from daq.campaign.manifest import INTERRUPTED, LOCK_NAME
from daq.core.errors import ConfigError, InputFileError, InterruptedByUserError
from daq.core.files import written_whole

if TYPE_CHECKING:
    import pandas as pd

MANIFEST = "manifest.json"
PARTS = "parts"
RECORDINGS = "recordings"
FORMAT_VERSION = 1

NOT_DONE = (ERROR, INTERRUPTED)
"""Outcomes of points that a resumed sweep runs again: every other outcome is a result."""

SweepWork = Task | PointBatch | StabilityTask

BATCH_TICKS = 100_000
"""Ticks of compiled trials a worker runs as one task: about a tenth of a second, so a
task's own cost (sending it, its row back) is small beside its trials'."""
BATCHES_PER_WORKER = 8
"""At least this many tasks a worker, so that the workers finish together."""


class SweepStore:
    """A sweep's folder: ``manifest.json`` and ``parts/*.parquet``, each written to a
    temporary file and renamed into place, so every file present is whole."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.parts = folder / PARTS
        self.manifest_path = folder / MANIFEST

    def manifest(self) -> dict[str, Any]:
        try:
            data: dict[str, Any] = json.loads(self.manifest_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputFileError(self.folder, f"is not a sweep folder (no {MANIFEST})") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise InputFileError(self.manifest_path, f"cannot be read: {exc}") from None
        return data

    def open(self, plan: SweepPlan, *, resume: bool) -> dict[str, Any]:
        if self.folder.exists() and not self.folder.is_dir():
            raise ConfigError(f"--out {self.folder} is a file, not a folder")
        if resume:
            if not self.manifest_path.exists():
                raise ConfigError(f"--resume: {self.folder} holds no sweep to resume")
            manifest = self.manifest()
            if manifest.get("plan_sha256") != plan.digest:
                raise ConfigError(
                    f"--resume: {self.folder} holds a sweep of another plan "
                    f"({manifest.get('plan', {}).get('source', '?')}); choose another --out"
                )
            return manifest
        if self.manifest_path.exists():
            raise ConfigError(
                f"--out {self.folder} already holds a sweep; pass --resume to finish it "
                "or choose another --out"
            )
        if self.folder.is_dir() and any(p.name != LOCK_NAME for p in self.folder.iterdir()):
            raise ConfigError(f"--out {self.folder} is not empty; choose a new or empty folder")
        try:
            self.parts.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out {self.folder}: cannot write there ({exc.strerror})") from None
        manifest = {
            "format": FORMAT_VERSION,
            "kind": "daq sweep",
            "plan": {"name": plan.name, "source": plan.source, **plan.describe()},
            "plan_text": plan.text,
            "plan_sha256": plan.digest,
            "axes": list(plan.axes),
            "grid_axes": grid_columns(plan),
            "points": plan.size,
            "created_utc": _now(),
            "runs": [],
            "parts": [],
        }
        self.write_manifest(manifest)
        return manifest

    def write_manifest(self, manifest: Mapping[str, Any]) -> None:
        _atomic_write(self.manifest_path, (json.dumps(manifest, indent=2) + "\n").encode())

    def part_files(self, kind: str) -> list[Path]:
        return sorted(self.parts.glob(f"{kind}-*.parquet")) if self.parts.is_dir() else []

    def read(self, kind: str) -> pd.DataFrame:
        import pandas as pd

        frames = [pd.read_parquet(path) for path in self.part_files(kind)]
        frames = [frame for frame in frames if len(frame)]
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()

    def finished_points(self) -> set[str]:
        """Points with a result: every row but those whose trial could not be run."""
        done: set[str] = set()
        for path in self.part_files("trials"):
            frame = _read_columns(path, ["point_id", "outcome"])
            done.update(frame.loc[~frame["outcome"].isin(NOT_DONE), "point_id"].astype(str))
        return done

    def finished_keys(self) -> set[str]:
        done: set[str] = set()
        for path in self.part_files("stability"):
            done.update(_read_columns(path, ["controller_key"])["controller_key"].astype(str))
        return done

    def write_part(self, kind: str, rows: Sequence[Mapping[str, Any]]) -> Path:
        import pandas as pd

        existing = self.part_files("trials") + self.part_files("stability")
        number = 1 + max((int(p.stem.rsplit("-", 1)[1]) for p in existing), default=0)
        path = self.parts / f"{kind}-{number:06d}.parquet"
        frame = pd.DataFrame(list(rows))
        with written_whole(path) as temporary:
            frame.to_parquet(temporary, engine="pyarrow", index=False)
        return path


def _read_columns(path: Path, columns: list[str]) -> pd.DataFrame:
    import pandas as pd

    return pd.read_parquet(path, columns=columns)


def _atomic_write(path: Path, data: bytes) -> None:
    with written_whole(path) as temporary:
        temporary.write_bytes(data)


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


@dataclass(frozen=True)
class SweepSummary:
    folder: Path
    total: int
    skipped: int
    ran: int
    failed: int
    wall_s: float
    trial_s: float
    """Summed wall time of the trials themselves, on the workers."""
    task_s: float
    """Summed wall time of the tasks on the workers (a trial, reading it, scoring it)."""
    startup_s: float = 0.0
    """Before the first submission, outside ``wall_s``: the workers' preload
    (:meth:`Executor.warm`) and this process importing the Parquet writer."""


class TableStore:
    """A sweep's rows as it runs: buffered, and written as a part every ``batch_rows`` rows
    or ``flush_s`` seconds and when the run ends, however it ends."""

    def __init__(
        self,
        plan: SweepPlan,
        out: Path,
        progress: Progress,
        *,
        batch_rows: int = 256,
        flush_s: float = 10.0,
    ) -> None:
        self.plan, self.out, self.progress = plan, out, progress
        self.folder = SweepStore(out)
        self.batch_rows, self.flush_s = batch_rows, flush_s
        self.manifest: dict[str, Any] = {}
        self.run_info: dict[str, Any] = {}
        self.buffers: dict[str, list[dict[str, Any]]] = {"trials": [], "stability": []}
        self.last_flush = time.monotonic()
        self.trial_s = self.task_s = self.startup_s = 0.0

    def open(self, executor: Executor, *, resume: bool, keep_recordings: bool) -> list[SweepWork]:
        """The folder opened (or resumed) and this run noted in its manifest; the work left:
        β for each controller without it, then every point without a row."""
        trials = self.plan.trials or ()
        self.manifest = self.folder.open(self.plan, resume=resume)
        done = self.folder.finished_points() if resume else set()
        todo = [trial for trial in trials if trial.point.point_id not in done]
        keys = sorted({controller_key(t.point.settings) for t in trials} - {""})
        if self.plan.stability.beta == "off":
            keys = []
        finished_keys = self.folder.finished_keys() if resume else set()
        recordings = None
        if keep_recordings:
            (self.out / RECORDINGS).mkdir(exist_ok=True)
            recordings = str(self.out / RECORDINGS)
        self.progress.skipped = len(trials) - len(todo)
        self.run_info = {
            "started_utc": _now(),
            "executor": executor.describe(),
            "resumed": resume,
            "skipped": self.progress.skipped,
            "status": "running",
        }
        self.manifest["runs"].append(self.run_info)
        self.folder.write_manifest(self.manifest)
        stability = [StabilityTask(k, self.plan.stability) for k in keys if k not in finished_keys]
        points = [Task(t.point, t.spec, t.plant, recordings) for t in todo]
        if executor.in_process:  # nothing to send: a point a job
            return [*stability, *points]
        return [*stability, *batches(points, _workers(executor))]

    def warm(self, executor: Executor, work: Sequence[SweepWork]) -> None:
        """Start-up, paid once and kept out of the sweep's clock: each worker imports the
        trial stack and runs a short trial, and this process imports what writes the parts,
        before any task is submitted."""
        tasks = [item for item in work if isinstance(item, Task)]
        tasks += [item.tasks[0] for item in work if isinstance(item, PointBatch)]
        if not tasks:
            return
        warming = time.monotonic()
        executor.warm(tasks[0])
        for module in ("pandas", "pyarrow.parquet"):  # what SweepStore.write_part uses
            importlib.import_module(module)
        self.startup_s = time.monotonic() - warming
        self.progress.started = self.last_flush = time.monotonic()

    # -- the engine's side ----------------------------------------------------------------

    def start(self, work: SweepWork, in_process: bool) -> tuple[Callable[[Any], Any], Any]:
        if isinstance(work, StabilityTask):
            return jobs.run_stability, work
        if isinstance(work, PointBatch):
            return jobs.run_batch, work
        return jobs.run_point, work

    def finish(self, work: SweepWork, row: Any) -> Recorded:
        if isinstance(work, PointBatch):
            return self._finish_batch(work, row)
        kind = "trials" if isinstance(work, Task) else "stability"
        if kind == "trials" and row.get("outcome") == INTERRUPTED:
            # No result: the point keeps no row (nor counts as done), and --resume runs it,
            # as it runs a point abandoned before it came back.
            by = str(row.get("reason", "")).removeprefix("interrupted by ")
            return Recorded(trial=False, ok=False, interrupted=by)
        self.buffers[kind].append(row)
        if kind == "trials":
            if math.isfinite(row.get("trial_wall_s", math.nan)):
                self.trial_s += row["trial_wall_s"]
            self.task_s += row.get("task_wall_s", 0.0)
        self._flush_if_due()
        return Recorded(trial=kind == "trials", ok=row.get("outcome") == "success")

    def _finish_batch(self, batch: PointBatch, rows: list[dict[str, Any]]) -> Recorded:
        """A batch's rows, each as a point's; progress counted here, a trial a row (the
        engine counts a result as one trial)."""
        stop = None
        for task, row in zip(batch.tasks, rows, strict=False):
            recorded = self.finish(task, row)
            if recorded.trial:
                self.progress.done += 1
                self.progress.failed += not recorded.ok
            stop = stop or recorded.interrupted
        return Recorded(trial=False, interrupted=stop)

    def failed(self, work: SweepWork, error: BaseException) -> Recorded:
        """The task raised or its worker was lost: a row that says so, and the sweep goes on."""
        if isinstance(work, PointBatch):
            return self._finish_batch(work, [_lost("trials", task, error) for task in work.tasks])
        kind = "trials" if isinstance(work, Task) else "stability"
        return self.finish(work, _lost(kind, work, error))

    def abandon(self, work: SweepWork, by: str) -> None:
        pass  # a point without a row is run by the next --resume

    def idle(self) -> None:
        pass

    def stopped(self, by: str) -> InterruptedByUserError:
        finished = self.progress.skipped + self.progress.done
        return InterruptedByUserError(
            by,
            f"interrupted: {finished} of {self.progress.total} points done and kept in "
            f"{self.out}; finish with --resume",
        )

    def close(self, status: str) -> None:
        self.run_info["status"] = status
        self.run_info["ended_utc"] = _now()
        self.flush()

    def flush(self) -> None:
        for kind, rows in self.buffers.items():
            if rows:
                self.manifest["parts"].append(self.folder.write_part(kind, rows).name)
                rows.clear()
        self.run_info["done"], self.run_info["failed"] = self.progress.done, self.progress.failed
        self.folder.write_manifest(self.manifest)
        self.last_flush = time.monotonic()

    def _flush_if_due(self) -> None:
        rows = len(self.buffers["trials"]) + len(self.buffers["stability"])
        if rows >= self.batch_rows or (rows and time.monotonic() - self.last_flush >= self.flush_s):
            self.flush()

    def summary(self) -> SweepSummary:
        return SweepSummary(
            self.out,
            self.progress.total,
            self.progress.skipped,
            self.progress.done,
            self.progress.failed,
            self.progress.elapsed_s,
            self.trial_s,
            self.task_s,
            self.startup_s,
        )


def batches(tasks: Sequence[Task], workers: int) -> list[Task | PointBatch]:
    """Consecutive points that run on the compiled kernel, in batches of at most
    :data:`BATCH_TICKS` ticks and :data:`BATCHES_PER_WORKER` batches a worker; any other
    point alone (a trial on the timing loop costs far more than its task)."""
    from daq.trial.engine import choose_engine

    share = max(1, math.ceil(len(tasks) / (workers * BATCHES_PER_WORKER)))
    work: list[Task | PointBatch] = []
    batch: list[Task] = []
    ticks = 0

    def close() -> None:
        if batch:
            work.append(PointBatch(tuple(batch)) if len(batch) > 1 else batch[0])
            batch.clear()

    for task in tasks:
        if choose_engine(task.spec) != "kernel":
            close()
            work.append(task)
            continue
        trial_ticks = task.spec.loop_settings().ticks
        if batch and (len(batch) >= share or ticks + trial_ticks > BATCH_TICKS):
            close()
        if not batch:
            ticks = 0
        batch.append(task)
        ticks += trial_ticks
    close()
    return work


def _workers(executor: Executor) -> int:
    if executor.capacity is not None:
        return executor.capacity
    described = executor.describe()
    return max(1, int(described.get("threads", described.get("workers", 1))))


def _lost(kind: str, item: Any, exc: BaseException) -> dict[str, Any]:
    """The row of a task whose worker raised or was lost."""
    reason = f"{type(exc).__name__}: {exc}"
    if kind == "stability":
        return {
            "controller_key": item.key,
            "beta_kind": item.settings.beta,
            "beta": math.nan,
            "beta_stable": False,
            "beta_reason": reason,
        }
    point = item.point
    return {
        "point": point.index,
        "point_id": point.point_id,
        "draw": point.draw,
        **point.values,
        "controller_key": controller_key(point.settings),
        "outcome": ERROR,
        "reason": reason,
    }


# --- reading a sweep back ---------------------------------------------------------------


def is_sweep(folder: Path) -> bool:
    return (folder / MANIFEST).is_file()


def load_sweep(folder: Path | str) -> pd.DataFrame:
    """A sweep folder as one DataFrame: a row per point (the latest, if one ran again),
    sorted by point, with ``beta`` and ``beta_stable`` joined on; the manifest in
    ``attrs["sweep"]``."""
    import pandas as pd

    store = SweepStore(Path(folder))
    manifest = store.manifest()
    trials = store.read("trials")
    if trials.empty:
        trials = pd.DataFrame(columns=["point", "point_id", "outcome", "controller_key"])
    trials = trials.drop_duplicates("point_id", keep="last")
    stability = store.read("stability")
    if not stability.empty:
        stability = stability.drop_duplicates("controller_key", keep="last")
        trials = trials.merge(
            stability[["controller_key", "beta", "beta_stable"]], on="controller_key", how="left"
        )
    trials = trials.sort_values("point", kind="stable").reset_index(drop=True)
    trials.attrs["sweep"] = manifest
    return trials
