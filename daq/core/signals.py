"""The signals that stop a run as Ctrl-C does, and signal handlers for the length of a block.

``kill`` sends SIGTERM and a dropped terminal or SSH session sends SIGHUP: a trial, a
schedule and a sweep stop safely on either, each exiting 128 + the signal's number.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator, Mapping
from typing import Any

STOPPING: dict[int, str] = {signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP"}
"""Signals that end a run as Ctrl-C does, by the name the harness reports them with."""


@contextlib.contextmanager
def handlers_for(handlers: Mapping[int, Any]) -> Iterator[None]:
    """``handlers`` installed for the block, the previous ones put back after; nothing in a
    thread other than the main one (only it receives signals)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.signal(signum, handler) for signum, handler in handlers.items()}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
