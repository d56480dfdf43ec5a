"""The one campaign engine: planned trials, a store, an executor.

:func:`run` takes the work a store has left to do (a schedule's runs, a sweep's points and
its β tasks), submits each to an :class:`~daq.campaign.executors.Executor` as the store
says (:meth:`Store.start`: a manifest row written, the job to run), at most the executor's
capacity at a time, and hands every result back to the store (:meth:`Store.finish`) as it
comes, counting progress. Both front ends, ``daq schedule`` (:mod:`daq.campaign.schedule`)
and ``daq sweep`` (:mod:`daq.campaign.sweep`), run through it, so they resume, run in
parallel and stop the same way:

* a stop signal (Ctrl-C, SIGTERM, SIGHUP) starts no more trials; the trials running end
  interrupted (this process's one itself; a pool's workers are passed the signal; Dask's
  tasks are cancelled), every finished one is kept, and the run ends with
  :class:`~daq.core.errors.InterruptedByUserError` (exit 128 + the signal), the store's
  message saying how to resume;
* an error the store says stops the run (a trial that ended early in a schedule, a manifest
  that cannot be written) starts no more trials either; the running ones are recorded.
"""

from __future__ import annotations

import collections
import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

from daq.campaign.executors import Executor
from daq.campaign.stopping import (
    STOP_SIGNALS,
    Terminated,
    signals_flagged,
    signals_raised,
    stopped_by,
)
from daq.core.errors import DaqError, InterruptedByUserError

SIGNAL_POLL_S = 0.2
"""How often the engine looks for a stop signal while workers elsewhere run trials."""

Work = TypeVar("Work")
Work_contra = TypeVar("Work_contra", contravariant=True)


@dataclass
class Progress:
    """Where a campaign is, for a progress display."""

    total: int
    done: int = 0
    failed: int = 0
    skipped: int = 0
    started: float = field(default_factory=time.monotonic)

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    @property
    def rate(self) -> float:
        """Trials finished per second in this run."""
        return self.done / self.elapsed_s if self.done and self.elapsed_s > 0 else 0.0


@dataclass(frozen=True)
class Recorded:
    """What the store made of a result."""

    trial: bool = True
    """It was a trial (progress counts trials, not a sweep's β tasks)."""
    ok: bool = True
    stop: BaseException | None = None
    """The error that stops the run, if this result should."""
    interrupted: str | None = None
    """The trial was ended by this stop signal: the run stops as if it had come here."""


class Store(Protocol[Work_contra]):
    """A campaign's folder as the engine sees it (:mod:`daq.campaign.store`,
    :mod:`daq.campaign.table`)."""

    def start(self, work: Work_contra, in_process: bool) -> tuple[Callable[[Any], Any], Any]:
        """Note that ``work`` starts (its manifest row); the job to run and its item."""
        ...

    def finish(self, work: Work_contra, result: Any) -> Recorded: ...

    def failed(self, work: Work_contra, error: BaseException) -> Recorded:
        """The job raised, or its worker was lost."""
        ...

    def abandon(self, work: Work_contra, by: str) -> None:
        """A stop signal left ``work`` without a result."""
        ...

    def idle(self) -> None:
        """Called while jobs run, before each wait."""
        ...

    def stopped(self, by: str) -> InterruptedByUserError:
        """The error a stop by ``by`` ends the run with (read once the run has ended)."""
        ...

    def close(self, status: str) -> None:
        """The run ended: ``finished``, ``interrupted`` or ``failed``."""
        ...


def run(
    work: Sequence[Work],
    store: Store[Work],
    executor: Executor,
    progress: Progress,
    *,
    on_progress: Callable[[Progress], None] | None = None,
    poll_s: float = SIGNAL_POLL_S,
) -> None:
    """Run every item of ``work`` on ``executor`` into ``store`` (see the module's notes)."""
    state = _Run(work, store, executor, progress, on_progress)
    try:
        with contextlib.ExitStack() as stack:
            stack.callback(executor.close)  # a pool's workers end with the run
            if executor.flags_signals:
                stack.enter_context(signals_flagged(state.signalled))
            else:
                stack.enter_context(signals_raised())
            state.loop(poll_s)
    except (KeyboardInterrupt, Terminated) as stop:
        state.interrupted(stopped_by(stop))
    except BaseException:
        store.close("failed")
        raise
    state.end()


class _Run(Generic[Work]):
    """One run of the engine: what waits, what runs, and what stops it."""

    def __init__(
        self,
        work: Sequence[Work],
        store: Store[Work],
        executor: Executor,
        progress: Progress,
        on_progress: Callable[[Progress], None] | None,
    ) -> None:
        self.waiting = collections.deque(work)
        self.store, self.executor, self.progress = store, executor, progress
        self.on_progress = on_progress
        self.running: dict[int, tuple[Any, Work]] = {}
        self.stop: BaseException | str | None = None
        """The first thing that stopped the run: an error, or the name of a stop signal."""
        self.signalled: list[int] = []

    def loop(self, poll_s: float) -> None:
        passed_on = False
        self.report()
        while self.waiting or self.running:
            self.submit_more()
            if not self.running:
                break
            self.store.idle()
            done = self.executor.wait([handle for handle, _ in self.running.values()], poll_s)
            if self.signalled and not passed_on:
                passed_on = True
                self.executor.interrupt(self.signalled[0])
                self.stop = self.stop or STOP_SIGNALS[self.signalled[0]]
            for handle, result in done:  # every finished trial recorded, after a stop too
                self.take(handle, result)
                self.report()

    def submit_more(self) -> None:
        capacity = self.executor.capacity
        while self.waiting and self.stop is None and not self.signalled:
            if capacity is not None and len(self.running) >= capacity:
                return
            work = self.waiting.popleft()
            try:
                fn, item = self.store.start(work, self.executor.in_process)
            except DaqError as exc:  # the manifest cannot be written: start no more
                self.stop = exc
                return
            handle = self.executor.submit(fn, item)
            self.running[id(handle)] = (handle, work)

    def take(self, handle: Any, result: Any) -> None:
        """A result into the store; the work stays running until the store has it, so a
        stop signal in the middle leaves it to :meth:`interrupted`."""
        _, work = self.running[id(handle)]
        if isinstance(result, BaseException):
            recorded = self.store.failed(work, result)
        else:
            recorded = self.store.finish(work, result)
        del self.running[id(handle)]
        if recorded.trial:
            self.progress.done += 1
            self.progress.failed += not recorded.ok
        self.stop = self.stop or recorded.stop or recorded.interrupted

    def report(self) -> None:
        if self.on_progress is not None:
            self.on_progress(self.progress)

    def interrupted(self, by: str) -> None:
        """A stop signal raised here: keep what finished, cancel the rest, stop."""
        handles = [handle for handle, _ in self.running.values()]
        with contextlib.suppress(KeyboardInterrupt, Terminated):
            for handle, result in self.executor.finished(handles):
                self.take(handle, result)
        self.executor.cancel([handle for handle, _ in self.running.values()])
        for _, work in self.running.values():
            self.store.abandon(work, by)
        self.running.clear()
        self.stop = self.stop or by

    def end(self) -> None:
        stop = self.stop
        if stop is None:
            self.store.close("finished")
            return
        if isinstance(stop, str):
            stop = self.store.stopped(stop)
        self.store.close("interrupted" if isinstance(stop, InterruptedByUserError) else "failed")
        raise stop
