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
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any, ClassVar

from daq.samples import Outcome, Subscriber, TickSample

log = logging.getLogger(__name__)

VIEW_EVENT = "view"
"""The event kind of a view's failure."""


class View:
    """A subscriber that shows the trial and nothing else; its failure is not the trial's.

    Subclasses override what they need; every method does nothing by default.
    """

    name: ClassVar[str] = "view"
    """How a failure names the view: ``"live view"``, ``"Foxglove server"``."""

    def start(self, info: dict[str, Any]) -> None:
        pass

    def sample(self, sample: TickSample) -> None:
        pass

    def event(self, time_s: float, kind: str, message: str) -> None:
        pass

    def stop(self, outcome: Outcome) -> None:
        pass

    def close(self) -> None:
        """Release what the view holds (a terminal panel, a thread, a server) after it
        failed; it gets no ``stop``. Must not raise."""


class ViewGroup:
    """The recorder and the views behind it, as one subscriber (see the module's doc)."""

    def __init__(self, recorder: Subscriber, views: Sequence[View]) -> None:
        self.recorder = recorder
        self.views = list(views)
        self.failures: list[str] = []
        """Every view failure, as written to the recording."""

    def start(self, info: dict[str, Any]) -> None:
        self.recorder.start(info)  # raises: the trial cannot start
        for view in self.views:
            try:
                view.start(info)
            except Exception as exc:
                self._drop(view, "start", 0.0, exc)

    def sample(self, sample: TickSample) -> None:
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
        # Views first: a failure here is still written before the recording's footer.
        for view in self.views:
            try:
                view.stop(outcome)
            except Exception as exc:
                self._drop(view, "stop", outcome.end_time_s, exc, stopping=True)
        self.recorder.stop(outcome)

    def _drop(
        self, view: View, where: str, time_s: float, exc: Exception, *, stopping: bool = False
    ) -> None:
        self.views = [v for v in self.views if v is not view]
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


def with_views(recorder: Subscriber, subscribers: Sequence[Subscriber]) -> list[Subscriber]:
    """The subscribers a trial runs with: the recorder with every :class:`View` among
    ``subscribers`` behind it in a :class:`ViewGroup` (the recorder alone if there are
    none, so a trial without views pays nothing), then the other subscribers."""
    views = [s for s in subscribers if isinstance(s, View)]
    others = [s for s in subscribers if not isinstance(s, View)]
    return [ViewGroup(recorder, views) if views else recorder, *others]
