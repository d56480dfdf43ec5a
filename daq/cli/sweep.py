"""``daq sweep``: a plan's points as simulated trials on Dask, written as a Parquet table."""

from __future__ import annotations

import contextlib
import datetime as dt
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.core.errors import ConfigError, InterruptedByUserError, SchedulerError
from daq.core.signals import STOPPING, handlers_for

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress as RichProgress

    from daq.campaign.engine import Progress


_PlanNameOption = Annotated[
    str | None,
    typer.Argument(metavar="PLAN", help="A sweep plan .toml file, or a shipped one's name."),
]
_OutOption = Annotated[
    Path | None,
    typer.Option("--out", "-o", help="Folder for the table.", show_default="runs/<plan>-<time>/"),
]
_WorkersOption = Annotated[
    int | None,
    typer.Option(help="Worker processes of the local cluster (one thread each).", show_default="2"),
]
_JobsOption = Annotated[
    int | None,
    typer.Option(
        "--jobs",
        "-j",
        help="Run the trials in this many processes on this machine instead of on Dask "
        "(1: in this process).",
    ),
]
_SchedulerOption = Annotated[
    str | None,
    typer.Option(
        help="A running Dask scheduler's address (tcp://HOST:PORT or tls://HOST:PORT) instead."
    ),
]
_SecurityOption = Annotated[
    Path | None,
    typer.Option(
        help="For a tls:// --scheduler: a TOML file naming this client's TLS files "
        "(tls_ca_file, tls_client_cert, tls_client_key)."
    ),
]
_ResumeOption = Annotated[
    bool, typer.Option(help="Finish the sweep in --out: run only the points without a row.")
]
_KeepRecordingsOption = Annotated[
    bool, typer.Option(help="Keep every trial's MCAP in <out>/recordings/.")
]
_FlushEveryOption = Annotated[
    float,
    typer.Option(help="Write finished rows at least this often, seconds (and on any exit)."),
]
_DryRunOption = Annotated[
    bool, typer.Option(help="Print the plan's size, then check every point; run nothing.")
]
_MaxTrialsOption = Annotated[
    int | None,
    typer.Option(
        help="Refuse a plan of more trials than this (a typo in an axis, most likely).",
        show_default="100000",
    ),
]


def sweep(
    plan_name: _PlanNameOption = None,
    out: _OutOption = None,
    workers: _WorkersOption = None,
    jobs: _JobsOption = None,
    scheduler: _SchedulerOption = None,
    security: _SecurityOption = None,
    resume: _ResumeOption = False,
    keep_recordings: _KeepRecordingsOption = False,
    flush_every: _FlushEveryOption = 10.0,
    dry_run: _DryRunOption = False,
    max_trials: _MaxTrialsOption = None,
    list_builtin: Annotated[bool, typer.Option("--list", help="List the shipped plans.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Run a sweep plan's trials on the simulated limb, on Dask, into a Parquet table.

    Example: daq sweep robust-vs-measured --out runs/rvm --workers 2; daq plot runs/rvm -o map.png
    """
    from daq.campaign.sweep import builtin_sweeps, interrupted_by, read_security

    if list_builtin or plan_name is None:
        for name, about in builtin_sweeps().items():
            print(f"{name:<22} {about}")
        return
    _check_where(jobs, workers, scheduler)
    max_trials = _check_options(flush_every, resume, out, max_trials, security, scheduler)
    credentials = read_security(security) if security is not None else None
    try:
        with _signals_as_interrupt():
            _sweep(
                plan_name,
                out,
                (jobs, workers, scheduler),
                credentials,
                resume,
                keep_recordings,
                flush_every,
                dry_run,
                max_trials,
                quiet,
            )
    except KeyboardInterrupt as exc:  # before the sweep started: nothing was written
        raise InterruptedByUserError(
            interrupted_by(exc), "interrupted before any trial ran"
        ) from None


def _check_options(
    flush_every: float,
    resume: bool,
    out: Path | None,
    max_trials: int | None,
    security: Path | None,
    scheduler: str | None,
) -> int:
    """Options that do not go together, or out of range, in one line; the trial limit."""
    from daq.campaign.sweep import MAX_TRIALS

    if not 0.1 <= flush_every <= 3600:
        raise ConfigError(
            f"--flush-every must be between 0.1 and 3600 seconds, got {flush_every:g}"
        )
    if resume and out is None:
        raise ConfigError("--resume needs the sweep's folder: --out DIR")
    if max_trials is None:
        max_trials = MAX_TRIALS
    if max_trials < 1:
        raise ConfigError(f"--max-trials must be at least 1, got {max_trials}")
    if security is not None and scheduler is None:
        raise ConfigError("--security is for --scheduler: the local cluster makes its own")
    if security is not None and not str(scheduler).startswith("tls://"):
        raise ConfigError(f"--security needs a tls:// --scheduler address, got {scheduler}")
    return max_trials


def _check_where(jobs: int | None, workers: int | None, scheduler: str | None) -> None:
    """Where the trials run: --jobs (processes here), --workers (a local Dask cluster) or
    --scheduler (a running one), one at most."""
    given = [name for name, value in (("--jobs", jobs), ("--workers", workers)) if value]
    if scheduler is not None:
        given.append("--scheduler")
    if len(given) > 1:
        which = "all three" if len(given) == 3 else f"both {given[0]} and {given[1]}"
        raise ConfigError(
            "give --jobs (processes here), --workers (a local cluster) or --scheduler "
            f"(a running one), not {which}"
        )
    if jobs is not None and not 1 <= jobs <= 256:
        raise ConfigError(f"--jobs must be between 1 and 256, got {jobs}")
    if workers is not None and not 1 <= workers <= 256:
        raise ConfigError(f"--workers must be between 1 and 256, got {workers}")


def _executor(
    where: tuple[int | None, int | None, str | None], credentials: dict[str, str] | None
) -> contextlib.AbstractContextManager[Any]:
    """The executor the options ask for, closed on every exit."""
    from daq.campaign.executors import InlineExecutor, ProcessExecutor

    jobs, workers, scheduler = where
    if jobs is not None:
        return contextlib.nullcontext(ProcessExecutor(jobs) if jobs > 1 else InlineExecutor())
    return _Cluster(workers, scheduler, credentials)


def _sweep(
    plan_name: str,
    out: Path | None,
    where: tuple[int | None, int | None, str | None],
    credentials: dict[str, str] | None,
    resume: bool,
    keep_recordings: bool,
    flush_every: float,
    dry_run: bool,
    max_trials: int,
    quiet: bool,
) -> None:
    from dataclasses import replace

    from daq.campaign.sweep import check_size, checked_points, load_plan, run_sweep

    plan = load_plan(plan_name, check=False)  # counted from its axes, before any is expanded
    if dry_run:
        axes = ", ".join(
            [f"{axis} ({len(values)})" for axis, values in plan.grid.items()]
            + [f"{axis} (random)" for axis in plan.random]
        )
        print(f"{plan.source}: {plan.size} points; axes: {axes or 'none'}", flush=True)
    check_size(plan, max_trials)
    plan = replace(plan, trials=checked_points(plan, max_trials))
    if dry_run:
        print(f"all {plan.size} points valid")
        return
    folder = out or Path("runs") / f"{plan.name}-{dt.datetime.now():%Y%m%d-%H%M%S}"
    with _executor(where, credentials) as executor:
        display = _Display(quiet)
        try:
            summary = run_sweep(
                plan,
                folder,
                executor,
                resume=resume,
                keep_recordings=keep_recordings,
                flush_s=flush_every,
                on_progress=display.update,
            )
        finally:
            display.stop()
    print(
        f"{folder}: {summary.ran} points run, {summary.skipped} already done, "
        f"{summary.failed} did not succeed, {summary.wall_s:.1f} s "
        f"(and {summary.startup_s:.1f} s preloading the workers)"
    )
    if summary.failed:
        print("the failed points have rows with their outcome and reason (daq.load_sweep)")


class _Cluster:
    """A Dask client on a local cluster or a running scheduler, closed on every exit.

    The local cluster speaks TLS with credentials made for it and held in memory
    (``Security.temporary()``): its scheduler and workers listen on 127.0.0.1, where any
    local user could otherwise connect and run code as this one. A running scheduler is
    reached with the TLS files of ``security`` (:func:`daq.campaign.sweep.read_security`), or with
    Dask's own configuration (``distributed.comm.tls.*``) when none is given."""

    def __init__(
        self, workers: int | None, scheduler: str | None, security: dict[str, str] | None
    ) -> None:
        self.workers = workers or 2
        self.scheduler = scheduler
        self.security = security
        self.cluster: Any = None
        self.client: Any = None
        self.settings = contextlib.ExitStack()

    def __enter__(self) -> Any:
        import logging
        import os

        # Dask logs every worker start and stop; a user wants the bar and errors only. The
        # variable reaches the local cluster's worker processes, which log on their own.
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")
        import dask
        from distributed import Client, LocalCluster, Security

        from daq.campaign.sweep import DASK_CONFIG, DaskExecutor

        if self.scheduler is not None:
            security = self._credentials(Security)
        else:
            security = Security.temporary()
        self.settings.enter_context(dask.config.set(DASK_CONFIG))

        logging.getLogger("distributed").setLevel(logging.ERROR)
        # distributed's client can race its own teardown when a sweep is cancelled, and
        # tornado then logs the internal traceback (a NameError in distributed.utils); the
        # sweep's own outcome is reported in one line, so keep that noise off the terminal.
        logging.getLogger("tornado.application").setLevel(logging.CRITICAL)
        try:
            if self.scheduler is not None:
                self.client = Client(self.scheduler, security=security, timeout="10s")
            else:
                # Ctrl-C at a terminal, and the hangup of a dropped SSH session, reach every
                # process of the group. The workers start with SIGINT and SIGHUP ignored
                # (they inherit that), so only this process handles them: it keeps the
                # finished rows, then closing the cluster stops the workers.
                with _interrupts_ignored():
                    self.cluster = LocalCluster(
                        n_workers=self.workers,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address="127.0.0.1:0",  # no fixed port to clash on
                        host="127.0.0.1",
                        security=security,
                    )
                self.client = Client(self.cluster)
        except (OSError, TimeoutError) as exc:
            self.__exit__(None, None, None)
            where = f"scheduler {self.scheduler}" if self.scheduler else "a local cluster"
            raise SchedulerError(f"cannot reach {where}: {exc}") from None
        except ValueError as exc:
            self.__exit__(None, None, None)
            raise SchedulerError(f"--scheduler {self.scheduler}: {exc}") from None
        return DaskExecutor(self.client)

    def _credentials(self, security_class: Any) -> Any:
        """The running scheduler's client credentials: the security file's, else Dask's
        configuration; a tls:// address with neither is refused here, not by a TypeError
        deep in distributed."""
        if self.security is not None:
            return security_class(require_encryption=True, **self.security)
        configured = security_class()
        if str(self.scheduler).startswith("tls://") and not configured.tls_ca_file:
            raise ConfigError(
                f"--scheduler {self.scheduler} speaks TLS: give --security FILE with "
                "the cluster's CA and this client's certificate and key"
            )
        return configured

    def __exit__(self, *exc: object) -> None:
        with _interrupts_ignored():  # a second Ctrl-C must not leave workers behind
            if self.client is not None:
                self.client.close()
            if self.cluster is not None:
                self.cluster.close()
        self.settings.close()


@contextlib.contextmanager
def _signals_as_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP (a dropped SSH session) stop a sweep the way Ctrl-C does:
    finished rows kept, workers stopped."""
    import signal

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    with handlers_for(dict.fromkeys(STOPPING, interrupt)):
        yield


@contextlib.contextmanager
def _interrupts_ignored() -> Iterator[None]:
    import signal

    with handlers_for({signal.SIGINT: signal.SIG_IGN, signal.SIGHUP: signal.SIG_IGN}):
        yield


class _Display:
    """Progress on stderr: a rich bar at a terminal; elsewhere (a log file, a pipe) a plain
    line every ``every_s`` seconds and one at the end, so a log shows how it went without
    a bar's control codes. A terminal that has gone (a dropped SSH session) ends the
    display, not the sweep."""

    def __init__(
        self,
        quiet: bool,
        console: Console | None = None,
        *,
        every_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
        name: str = "sweep",
    ) -> None:
        from daq.cli.console import stderr

        self.console = console or stderr
        self.quiet = quiet
        self.terminal = self.console.is_terminal
        self.every_s = every_s
        self.clock = clock
        self.name = name
        self.bar: RichProgress | None = None
        self.task: Any = None
        self.last: Progress | None = None
        self.printed_at: float | None = None
        self.printed: tuple[int, int] | None = None

    def update(self, progress: Progress) -> None:
        if self.quiet:
            return
        try:
            self._update(progress)
        except OSError:  # nowhere to show it: the rows are what matters
            self.quiet = True

    def _update(self, progress: Progress) -> None:
        if not self.terminal:
            self.last = progress
            now = self.clock()
            if progress.done and (self.printed_at is None or now - self.printed_at >= self.every_s):
                self._line(progress)
                self.printed_at = now
            return
        if self.bar is None:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn(f"[bold]{self.name}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[failed]} failed · {task.fields[rate]}"),
                TimeElapsedColumn(),
                TextColumn("left"),
                TimeRemainingColumn(),
                console=self.console,
            )
            self.task = self.bar.add_task(
                self.name,
                total=progress.total,
                completed=progress.skipped,
                failed=0,
                rate="",
            )
            self.bar.start()
        self.bar.update(
            self.task,
            completed=progress.skipped + progress.done,
            failed=progress.failed,
            rate=f"{progress.rate:.2f} trials/s" if progress.done else "starting",
        )

    def _line(self, progress: Progress) -> None:
        finished = progress.skipped + progress.done
        rate = progress.rate
        left = (progress.total - finished) / rate if rate > 0 else math.nan
        text = (
            f"{self.name}: {finished} of {progress.total} done, {progress.failed} failed, "
            f"{rate:.2f} trials/s"
        )
        if finished < progress.total and math.isfinite(left):
            text += f", about {left:.0f} s left"
        self.console.print(text, markup=False, highlight=False, soft_wrap=True)
        self.printed = (progress.done, progress.failed)

    def stop(self) -> None:
        # A terminal that has gone must not hide the error that ends the sweep.
        with contextlib.suppress(OSError):
            self._stop()

    def _stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()
        if self.quiet:
            return
        last = self.last
        if last is not None and last.done and self.printed != (last.done, last.failed):
            self._line(last)  # where it ended, unless the last line already said so
