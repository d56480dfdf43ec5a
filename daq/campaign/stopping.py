"""How a campaign stops: Ctrl-C, SIGTERM and SIGHUP, whichever front end and executor.

A trial takes the stop signals over while it runs (it ends safely, coils off, and comes back
interrupted; :func:`daq.trial.spec.run_trial`). Around it, the engine either lets them raise
(:func:`signals_raised`: trials run in this process, or wait on Dask's client) or only notes
them (:func:`signals_flagged`: a process pool, whose own locking an exception could land in
and leave stuck), then stops: no more trials start, the finished ones are kept, and the
campaign ends with :class:`~daq.core.errors.InterruptedByUserError` (exit 128 + the signal).
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

from daq.core.signals import STOPPING, handlers_for

STOP_SIGNALS: dict[int, str] = {signal.SIGINT: "Ctrl-C", **STOPPING}
"""The signals that stop a campaign: each ends the trial running as Ctrl-C does."""

INTERRUPTING_SIGNALS = ("SIGTERM", "SIGHUP")
"""Signals that stop a campaign as Ctrl-C does; raised as :class:`Terminated` (NAME), or by
the sweep's command as ``KeyboardInterrupt(NAME)``."""


class Terminated(BaseException):
    """SIGTERM or SIGHUP (its name the argument) outside a trial: handled as Ctrl-C is."""


def stopped_by(stop: BaseException) -> str:
    """``"SIGTERM"`` or ``"SIGHUP"`` for a stop raised for that signal, else ``"Ctrl-C"``."""
    if isinstance(stop, Terminated):
        return str(stop.args[0])
    if len(stop.args) == 1 and stop.args[0] in INTERRUPTING_SIGNALS:
        return str(stop.args[0])
    return "Ctrl-C"


def interrupted_by(interrupt: KeyboardInterrupt) -> str:
    """The name of what raised ``interrupt`` (see :func:`stopped_by`)."""
    return stopped_by(interrupt)


@contextlib.contextmanager
def signals_raised() -> Iterator[None]:
    """SIGTERM and SIGHUP raise :class:`Terminated` in the block, as Ctrl-C raises
    KeyboardInterrupt (a trial takes them over while it runs, and gives them back)."""

    def terminated(signum: int, frame: object) -> None:
        raise Terminated(STOP_SIGNALS[signum])

    with handlers_for(dict.fromkeys((signal.SIGTERM, signal.SIGHUP), terminated)):
        yield


@contextlib.contextmanager
def signals_flagged(signalled: list[int]) -> Iterator[None]:
    """Every stop signal appended to ``signalled`` in the block, and nothing raised."""
    with handlers_for(dict.fromkeys(STOP_SIGNALS, lambda signum, frame: signalled.append(signum))):
        yield


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Stop signals wait while the block writes a manifest; the first that came is
    delivered after it, unless the block raised (the campaign stops then anyway)."""
    arrived: list[int] = []
    with signals_flagged(arrived):
        yield
    if arrived:
        signal.raise_signal(arrived[0])


def worker_start() -> None:
    """A worker process holds back stop signals between trials (no traceback from an idle
    process; the campaign's process decides); its trials let them through (see
    :func:`daq.trial.spec.run_trial`), so one sent while a trial starts ends it at once."""
    signal.pthread_sigmask(signal.SIG_BLOCK, set(STOP_SIGNALS))
    # Not the campaign's own handlers, which a forked worker would otherwise start with.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
