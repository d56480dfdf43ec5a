"""Views: subscribers that only show a trial (the live panel, progress lines, the Foxglove
server), and the guard that keeps a broken one from ending it.

A trial's data is the recorder's: if it fails, the trial ends, as it must. A view's
failure costs only that view: :class:`ViewGroup` catches it, writes it to the recording as
a ``view`` event naming the view and its error (and tells the other views), closes the
view and drops it, and the trial goes on. Only exceptions are caught: a Ctrl-C in the
middle of a redraw still interrupts the trial.

:func:`with_views` is where a trial assembles its subscribers: the views ride behind the
recorder in one group, so every view has started after the recorder (its failure can be
written) and stops before it (a failure in ``stop`` is still written, before the footer).
Subscribers that are not views (a sweep's collector, whose data the result is made of)
keep today's rule: their failure ends the trial.

A view that draws (the live panel, progress lines) does it in the loop's idle time: it
names how often it wants to (``idle_every_s``) and the group hands :meth:`View.idle` to the
clock's :class:`~daq.core.clock.IdleWork`, guarded like the rest, so drawing runs on the loop's
thread between ticks, only when it fits before the next deadline. A view that seldom found
room is named in a warning when the trial ends.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

from daq.core.clock import IdleJob, IdleWork
from daq.core.samples import Outcome, Subscriber, TickSample

log = logging.getLogger(__name__)

VIEW_EVENT = "view"
"""The event kind of a view's failure."""


class View:
    """A subscriber that shows the trial and nothing else; its failure is not the trial's.

    Subclasses override what they need; every method does nothing by default.
    """

    name: ClassVar[str] = "view"
    """How a failure names the view: ``"live view"``, ``"Foxglove server"``."""

    live: ClassVar[bool] = False
    """The view must see each tick as it happens (a live server): a trial it watches runs
    on the timing loop, not the compiled kernel (which gives views its ticks after)."""

    idle_every_s: float | None = None
    """How often, in seconds of wall time, the view wants :meth:`idle` called once it has
    started (read after ``start``); None: never."""

    def start(self, info: dict[str, Any]) -> None:
        pass

    def sample(self, sample: TickSample) -> None:
        pass

    def event(self, time_s: float, kind: str, message: str) -> None:
        pass

    def stop(self, outcome: Outcome) -> None:
        pass

    def idle(self) -> None:
        """Work done in the loop's idle time (a redraw): on the loop's thread, between
        ticks, only when it fits before the next deadline, at most every
        :attr:`idle_every_s`; once more right after ``start``, to measure what it costs, so
        it should then do about as much as it will later (the live panel draws its lines
        without figures)."""

    def close(self) -> None:
        """Release what the view holds (a terminal panel, a thread, a server) after it
        failed; it gets no ``stop``. Must not raise."""


STARVED_S = 1.0
"""A view whose idle work waited longer than this (or than its own interval, if longer)
for room between ticks is named in a warning at the end of the trial."""


class ViewGroup:
    """The recorder and the views behind it, as one subscriber (see the module's doc).

    ``idle`` is the clock's idle work, where the views' :meth:`View.idle` runs; without it
    views are never given idle time.
    """

    def __init__(
        self, recorder: Subscriber, views: Sequence[View], idle: IdleWork | None = None
    ) -> None:
        self.recorder = recorder
        self.views = list(views)
        self.idle = idle
        self.failures: list[str] = []
        """Every view failure, as written to the recording."""
        self.jobs: dict[View, IdleJob] = {}
        """The idle work of every view that has some."""
        self._time_s = 0.0  # the latest sample's: when an idle failure happened

    def start(self, info: dict[str, Any]) -> None:
        self.recorder.start(info)  # raises: the trial cannot start
        for view in self.views:
            try:
                view.start(info)
                if self.idle is not None and view.idle_every_s is not None:
                    self.jobs[view] = self.idle.add(view.idle, view.idle_every_s)
            except Exception as exc:
                self._drop(view, "start", 0.0, exc)
        # Guarded only now: the first run, in add, fails as part of start.
        for view, job in self.jobs.items():
            job.work = self._guarded(view)

    def _guarded(self, view: View) -> Callable[[], None]:
        def idle() -> None:
            try:
                view.idle()
            except Exception as exc:
                self._drop(view, "idle", self._time_s, exc)

        return idle

    def sample(self, sample: TickSample) -> None:
        self._time_s = sample.time_s
        self.recorder.sample(sample)
        for view in self.views:
            try:
                view.sample(sample)
            except Exception as exc:
                self._drop(view, "sample", sample.time_s, exc)

    def event(self, time_s: float, kind: str, message: str) -> None:
        self.recorder.event(time_s, kind, message)
        for view in self.views:
            try:
                view.event(time_s, kind, message)
            except Exception as exc:
                self._drop(view, "event", time_s, exc)

    def stop(self, outcome: Outcome) -> None:
        # No more idle work once the trial is over, whatever the views' stop does.
        jobs, self.jobs = self.jobs, {}
        if self.idle is not None:
            for job in jobs.values():
                self.idle.remove(job)
        # Views first: a failure here is still written before the recording's footer.
        for view in self.views:
            try:
                view.stop(outcome)
            except Exception as exc:
                self._drop(view, "stop", outcome.end_time_s, exc, stopping=True)
        for view, job in jobs.items():
            if view in self.views:
                self._note_starved(view, job)
        self.recorder.stop(outcome)

    def _note_starved(self, view: View, job: IdleJob) -> None:
        """A warning if the view's idle work waited long for room between ticks."""
        assert self.idle is not None
        now = self.idle.monotonic()
        waited = job.waited_s(now)
        if waited <= max(STARVED_S, job.every_s):
            return
        log.warning(
            "the %s was updated %d times in %.1f s, not every %g s as it asks: an update "
            "(about %.2f ms) did not fit between ticks for up to %.1f s at a time, and waited "
            "rather than make a tick late",
            view.name,
            job.runs,
            now - job.added_s,
            job.every_s,
            1e3 * job.cost_s,
            waited,
        )

    def _drop(
        self, view: View, where: str, time_s: float, exc: Exception, *, stopping: bool = False
    ) -> None:
        self.views = [v for v in self.views if v is not view]
        job = self.jobs.pop(view, None)
        if job is not None and self.idle is not None:
            self.idle.remove(job)
        try:
            view.close()
        except Exception as close_exc:  # already failed once; say so, nothing more
            log.debug("closing the failed %s: %s", view.name, close_exc)
        message = f"the {view.name} failed in {where}: {type(exc).__name__}: {exc}" + (
            "" if stopping else "; it was dropped and the trial goes on"
        )
        self.failures.append(message)
        log.warning("%s at %.2f s", message, time_s)
        if stopping:
            self.recorder.event(time_s, VIEW_EVENT, message)
        else:
            self.event(time_s, VIEW_EVENT, message)


def with_views(
    recorder: Subscriber, subscribers: Sequence[Subscriber], idle: IdleWork | None = None
) -> list[Subscriber]:
    """The subscribers a trial runs with: the recorder with every :class:`View` among
    ``subscribers`` behind it in a :class:`ViewGroup` (the recorder alone if there are
    none, so a trial without views pays nothing), then the other subscribers. ``idle`` is
    the trial's clock's idle work, where the views draw."""
    views = [s for s in subscribers if isinstance(s, View)]
    others = [s for s in subscribers if not isinstance(s, View)]
    return [ViewGroup(recorder, views, idle) if views else recorder, *others]
