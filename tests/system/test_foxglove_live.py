"""``daq run --foxglove``: a Foxglove WebSocket client watches a trial while it records.

The client speaks the Foxglove WebSocket protocol as the app does. The SDK names the
subprotocol ``foxglove.sdk.v1`` (the same protocol as ``foxglove.websocket.v1``, renamed);
the client offers both, as the app does, and takes whichever the server picks.
"""

from __future__ import annotations

import asyncio
import json
import queue
import signal
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import pytest
import websockets

import daq
from daq.recording.schema import (
    EVENT_TOPIC,
    SAMPLE_FIELDS,
    SAMPLE_SCHEMA_NAME,
    SAMPLE_STRUCT,
    SAMPLE_TOPIC,
)
from tests.support import PYTHON, CliResult, assert_one_clear_line, default_sigint

SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
MESSAGE_DATA = 0x01
"""Server-to-client binary opcode: a message on a subscription."""
BINARY_HEADER = struct.Struct("<BIQ")  # opcode, subscription id, log time (ns)


def lines_of(stream: IO[str]) -> tuple[queue.Queue[str], threading.Thread]:
    """The stream's lines as they come, read by a thread (a pipe read blocks) that ends
    when the stream does."""
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in stream:
            lines.put(line)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    return lines, reader


def wait_for_url(lines: queue.Queue[str], seen: list[str], timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        seen.append(line)
        if "ws://" in line:
            return line[line.index("ws://") :].split()[0]
    raise AssertionError(f"no server URL within {timeout_s} s: {seen}")


async def watch(url: str) -> tuple[str | None, dict[str, Any], dict[str, dict[str, Any]], bytes]:
    """Connect, read the advertised channels, subscribe to the samples, take one message."""
    async with websockets.connect(url, subprotocols=list(SUBPROTOCOLS), open_timeout=30) as ws:  # type: ignore[arg-type]
        server_info = json.loads(await asyncio.wait_for(ws.recv(), 30))
        channels: dict[str, dict[str, Any]] = {}
        while not {SAMPLE_TOPIC, EVENT_TOPIC} <= set(channels):
            reply = json.loads(await asyncio.wait_for(ws.recv(), 30))
            if reply["op"] == "advertise":
                channels.update({c["topic"]: c for c in reply["channels"]})
        subscribe = {"id": 7, "channelId": channels[SAMPLE_TOPIC]["id"]}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [subscribe]}))
        while True:
            data = await asyncio.wait_for(ws.recv(), 30)
            if isinstance(data, bytes) and data[0] == MESSAGE_DATA:
                return ws.subprotocol, server_info, channels, data


@pytest.fixture
def live_trial(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], Path]]:
    out = tmp_path / "live.mcap"
    proc = subprocess.Popen(
        [
            *(PYTHON, "-m", "daq", "run", "--realtime", "-d", "60", "--out", str(out)),
            *("--foxglove", "--foxglove-port", "0"),  # any free port: it says which
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    try:
        yield proc, out
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def test_a_foxglove_client_sees_the_channels_and_receives_samples_live(
    live_trial: tuple[subprocess.Popen[str], Path],
) -> None:
    proc, out = live_trial
    assert proc.stderr is not None
    seen: list[str] = []
    lines, reader = lines_of(proc.stderr)
    url = wait_for_url(lines, seen, timeout_s=60)
    assert url.startswith("ws://127.0.0.1:")
    subprotocol, server_info, channels, data = asyncio.run(watch(url))
    received_ns = time.time_ns()

    assert subprotocol in SUBPROTOCOLS and server_info["op"] == "serverInfo"
    sample_channel, event_channel = channels[SAMPLE_TOPIC], channels[EVENT_TOPIC]
    assert (sample_channel["encoding"], sample_channel["schemaName"]) == ("cdr", SAMPLE_SCHEMA_NAME)
    assert sample_channel["schemaEncoding"] == "ros2msg"
    assert "float64 time_s" in sample_channel["schema"]
    assert (event_channel["encoding"], event_channel["schemaName"]) == ("json", "foxglove.Log")

    opcode, subscription, log_time = BINARY_HEADER.unpack_from(data)
    assert (opcode, subscription) == (MESSAGE_DATA, 7)
    payload = data[BINARY_HEADER.size :]
    assert len(payload) == SAMPLE_STRUCT.size  # one whole tick, as recorded
    fields = dict(
        zip(
            ["_cdr_header", *(f[0] for f in SAMPLE_FIELDS)],
            SAMPLE_STRUCT.unpack(payload),
            strict=True,
        )
    )
    assert fields["_cdr_header"] == b"\x00\x01\x00\x00"
    assert 0 <= fields["time_s"] < 60 and fields["tick"] == round(fields["time_s"] * 100)
    assert abs(received_ns - log_time) < 60e9  # stamped in Unix time, just now

    proc.send_signal(signal.SIGINT)  # enough seen: end the trial as a person would
    proc.wait(timeout=60)
    reader.join(timeout=30)
    seen.extend(lines.queue)
    assert proc.returncode == 130, "".join(seen)
    assert "Traceback" not in "".join(seen)
    frame = daq.load(out)
    assert frame.attrs["complete"] and fields["tick"] in set(frame["tick"])
    assert not [e for e in frame.attrs["events"] if e["kind"] == "view"]


def test_a_port_in_use_is_one_clear_error_before_anything_is_recorded(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = tmp_path / "never.mcap"
        result = cli("run", "-d", "1", "--foxglove", "--foxglove-port", str(port), "--out", out)
    assert_one_clear_line(result, f"127.0.0.1:{port}", "in use", "--foxglove-port")
    assert not out.exists()
