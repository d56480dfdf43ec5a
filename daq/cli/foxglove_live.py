"""A trial served live to the Foxglove app (``daq run --foxglove``).

The Foxglove SDK (PyPI ``foxglove-sdk``, an optional dependency: ``pip install
'daq[foxglove]'``) runs a WebSocket server on localhost speaking the Foxglove WebSocket
protocol. It serves the recording's own channels with the recording's own schemas and
bytes: ``/daq/sample`` (the ROS 2 CDR tick) and ``/daq/event`` (foxglove.Log in JSON), so
what the app shows live is what it shows when the recording is opened afterwards.

The server is started when the view is made, before the trial: a port in use or a missing
SDK is one clear error before anything is recorded. It is stopped when the trial stops.

Per tick: one check whether any client subscribes to the samples; only then is the
sample packed (the same ``struct.pack`` as the recorder's) and handed to the SDK, whose
own threads send it.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any, ClassVar

from daq.core.errors import LiveServerError
from daq.core.samples import Outcome, TickSample
from daq.core.views import View
from daq.recording.schema import (
    EVENT_JSONSCHEMA,
    EVENT_SCHEMA_NAME,
    EVENT_TOPIC,
    SAMPLE_MSGDEF,
    SAMPLE_SCHEMA_NAME,
    SAMPLE_TOPIC,
    encode_event,
    encode_sample,
)

if TYPE_CHECKING:
    from foxglove.websocket import WebSocketServer

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
"""Foxglove's own default: the app's "Foxglove WebSocket" connection suggests it."""
HOST = "127.0.0.1"
"""Localhost only: a trial is not published beyond this machine."""


class FoxgloveLive(View):
    """Serves a trial on ``ws://127.0.0.1:PORT`` (``port=0``: any free port, see
    :attr:`port`). Raises :class:`~daq.core.errors.LiveServerError` if it cannot."""

    name: ClassVar[str] = "Foxglove server"
    live: ClassVar[bool] = True

    def __init__(self, port: int = DEFAULT_PORT) -> None:
        if not 0 <= port <= 65535:
            raise LiveServerError(f"--foxglove-port must be from 0 to 65535, got {port}")
        try:
            import foxglove
        except ImportError:
            raise LiveServerError(
                "--foxglove needs the Foxglove SDK: pip install 'daq[foxglove]' "
                "(the foxglove-sdk package)"
            ) from None
        self._context = foxglove.Context()  # its own: channels of other trials never mix in
        try:
            self._server: WebSocketServer | None = foxglove.start_server(
                name="daq", host=HOST, port=port, context=self._context
            )
        except RuntimeError as exc:  # the SDK's FoxgloveError
            if "in use" in str(exc):
                raise LiveServerError(
                    f"cannot serve Foxglove on {HOST}:{port}: the port is in use; choose "
                    "another --foxglove-port (0 picks a free one)"
                ) from None
            raise LiveServerError(f"cannot serve Foxglove on {HOST}:{port}: {exc}") from None
        self.port = self._server.port
        self._samples = foxglove.Channel(
            SAMPLE_TOPIC,
            schema=foxglove.Schema(
                name=SAMPLE_SCHEMA_NAME, encoding="ros2msg", data=SAMPLE_MSGDEF.encode()
            ),
            message_encoding="cdr",
            context=self._context,
        )
        self._events = foxglove.Channel(
            EVENT_TOPIC,
            schema=foxglove.Schema(
                name=EVENT_SCHEMA_NAME, encoding="jsonschema", data=EVENT_JSONSCHEMA.encode()
            ),
            message_encoding="json",
            context=self._context,
        )
        # The SDK's own bound methods, looked up once: this is the tick's path.
        self._watched = self._samples.has_sinks
        self._send_sample = self._samples.base.log
        self._epoch_ns = time.time_ns()

    @property
    def url(self) -> str:
        return f"ws://{HOST}:{self.port}"

    def start(self, info: dict[str, Any]) -> None:
        self._epoch_ns = time.time_ns()  # trial time zero, as the recorder's (to microseconds)

    def sample(self, sample: TickSample) -> None:
        if self._watched():
            log_time = self._epoch_ns + round(sample.time_s * 1e9)
            self._send_sample(encode_sample(sample), log_time, None)

    def event(self, time_s: float, kind: str, message: str) -> None:
        log_time = self._epoch_ns + round(time_s * 1e9)
        self._events.log(encode_event(log_time, kind, message), log_time=log_time)

    def stop(self, outcome: Outcome) -> None:
        self.close()

    def close(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            try:
                server.stop()
            except Exception as exc:  # nothing is left to serve either way
                log.debug("stopping the Foxglove server: %s", exc)
