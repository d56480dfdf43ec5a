"""What watching a trial costs: the live panel, the progress lines and the Foxglove server.

python -m benchmarks views

* a 60 s simulated trial (flat out, virtual clock) with no view, with the live panel on a
  terminal (a forced rich terminal writing to /dev/null), with progress lines off a
  terminal, and with the Foxglove server up (no client, and a client subscribed to the
  samples); runs interleaved, the median of each, the no-view trial as the reference. The
  client runs in this process (websockets on a thread), so it competes with the trial for
  the GIL as the Foxglove app, another process, does not: an upper bound;
* per sample: the panel's ``sample`` and the view guard, the Foxglove view's without and
  with a subscriber;
* one redraw of the panel;
* real time: lateness p99 and max and skipped ticks of a 500 Hz trial (and a 100 Hz one)
  with no view and with the live panel (forced on: a rich terminal writing to /dev/null),
  interleaved (``DAQ_BENCH_PAIRS`` pairs at 500 Hz, 2 by default, one at 100 Hz),
  ``DAQ_BENCH_SECONDS`` each (10 by default), and how often the panel was redrawn: it
  draws in the loop's idle time, only when a redraw fits before the next tick.
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from rich.console import Console

from benchmarks import Result
from daq.cli.console import ProgressDisplay
from daq.core.samples import Outcome, Subscriber, TickSample
from daq.core.views import View, ViewGroup
from daq.recording.reader import load
from daq.trial.spec import TrialSpec, run_trial

REPEATS = 5
REALTIME_PAIRS = int(os.environ.get("DAQ_BENCH_PAIRS", "2"))
"""500 Hz real-time trials with no view and with the panel, one after the other."""
SPEC = TrialSpec(controller="svd-hanus", reference="figure8", duration_s=60.0)
INFO = {
    "spec": {"controller": "svd-hanus", "reference": "figure8", "driver": "sim"},
    "loop": {"duration_s": 60.0},
    "driver": {"name": "sim"},
}


def _sample(k: int) -> TickSample:
    t = k / 100.0
    return TickSample(k, t, 1e-4, 1.0, 2.0, 1.1, 2.1, t, k, 0.1, 0.2, 0.1, 0.2, k % 3 == 0, 0)


def _terminal() -> Console:
    return Console(file=open(os.devnull, "w"), force_terminal=True, width=100)


def _trial_s(folder: Path, views: Callable[[], Sequence[Subscriber]]) -> float:
    path = folder / f"t{len(os.listdir(folder))}.mcap"
    subscribers = views()
    start = time.perf_counter()
    assert run_trial(SPEC, path, subscribers=subscribers).ok
    return time.perf_counter() - start


def _per_sample_us(fn: Callable[[TickSample], None], n: int = 60_000) -> float:
    samples = [_sample(k) for k in range(n)]
    start = time.perf_counter()
    for s in samples:
        fn(s)
    return (time.perf_counter() - start) / n * 1e6


@contextmanager
def _subscribed_client(port: int) -> Iterator[None]:
    """A Foxglove WebSocket client on its own thread, subscribed to /daq/sample."""
    import websockets

    ready, done = threading.Event(), threading.Event()

    async def client() -> None:
        url = f"ws://127.0.0.1:{port}"
        protocols = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
        async with websockets.connect(url, subprotocols=protocols) as ws:  # type: ignore[arg-type]
            channels: dict[str, int] = {}
            while "/daq/sample" not in channels:
                reply = json.loads(await ws.recv())
                if reply["op"] == "advertise":
                    channels |= {c["topic"]: c["id"] for c in reply["channels"]}
            sub = {"id": 1, "channelId": channels["/daq/sample"]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            await asyncio.sleep(0.5)
            ready.set()
            while not done.is_set():
                try:
                    await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:  # the trial ended: the server stopped
                    return

    thread = threading.Thread(target=asyncio.run, args=(client(),), daemon=True)
    thread.start()
    ready.wait(30)
    try:
        yield
    finally:
        done.set()
        thread.join(10)


def _lateness(
    folder: Path, views: Sequence[Subscriber], seconds: float, rate_hz: float
) -> tuple[float, float, int]:
    """Lateness p99 and max (s) and skipped ticks of a real-time trial."""
    spec = TrialSpec(duration_s=seconds, rate_hz=rate_hz, realtime=True)
    path = folder / f"rt{len(os.listdir(folder))}.mcap"
    result = run_trial(spec, path, subscribers=views)
    lateness = load(path)["lateness_s"]
    return float(lateness.quantile(0.99)), float(lateness.max()), result.outcome.overruns


def _configurations() -> dict[str, Callable[[], Sequence[Subscriber]]]:
    """What a 60 s trial is run with, the reference (no view) first."""
    made: dict[str, Callable[[], Sequence[Subscriber]]] = {
        "no view": list,
        "live panel (terminal)": lambda: [ProgressDisplay(_terminal())],
        "progress lines (no terminal)": lambda: [
            ProgressDisplay(Console(file=open(os.devnull, "w")))  # noqa: SIM115
        ],
    }
    try:
        from daq.cli.foxglove_live import FoxgloveLive
    except ImportError:  # pragma: no cover - the SDK is an optional dependency
        return made
    made["Foxglove server, no client"] = lambda: [FoxgloveLive(0)]
    return made


def _with_client_s(folder: Path, repeat: int) -> float:
    from daq.cli.foxglove_live import FoxgloveLive

    server = FoxgloveLive(0)  # a trial's end stops its server
    with _subscribed_client(server.port):
        start = time.perf_counter()
        assert run_trial(SPEC, folder / f"fx{repeat}.mcap", subscribers=[server]).ok
        return time.perf_counter() - start


def run() -> list[Result]:
    results = []
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        # Interleaved, so a change of load on a shared machine falls on every one alike.
        configurations = _configurations()
        walls: dict[str, list[float]] = {label: [] for label in configurations}
        with_client = "Foxglove server, no client" in configurations
        if with_client:
            walls["Foxglove server, a client"] = []
        for repeat in range(REPEATS):
            for label, views in configurations.items():
                walls[label].append(_trial_s(folder, views))
            if with_client:
                walls["Foxglove server, a client"].append(_with_client_s(folder, repeat))
        bare = statistics.median(walls["no view"])
        for label, times in walls.items():
            wall = statistics.median(times)
            note = f"median of {REPEATS}" + (
                "" if label == "no view" else f", {100 * (wall / bare - 1):+.1f} % vs no view"
            )
            results.append(Result(f"60 s trial, {label}", wall, "s", note))

        panel = ProgressDisplay(_terminal(), auto_refresh=False)
        group = ViewGroup(View(), [panel])  # a recorder that does nothing: the guard alone
        group.start(INFO)
        panel_us = min(_per_sample_us(panel.sample) for _ in range(5))
        results.append(Result("panel sample()", panel_us, "µs/sample", "best of 5"))
        guarded = min(_per_sample_us(group.sample) for _ in range(5))
        results.append(Result("the same through the view guard", guarded, "µs/sample", "best of 5"))
        start = time.perf_counter()
        for _ in range(50):
            panel.refresh()
        results.append(Result("panel redraw", (time.perf_counter() - start) / 50 * 1e3, "ms"))
        group.stop(Outcome("success", "completed", 0, 0, 0.0, 0.0))
        if with_client:
            from daq.cli.foxglove_live import FoxgloveLive

            server = FoxgloveLive(0)
            server.start(INFO)
            idle = min(_per_sample_us(server.sample) for _ in range(5))
            with _subscribed_client(server.port):
                watched = min(_per_sample_us(server.sample) for _ in range(5))
            server.close()
            results.append(Result("Foxglove sample(), no client", idle, "µs/sample"))
            results.append(Result("Foxglove sample(), a client", watched, "µs/sample"))

        seconds = float(os.environ.get("DAQ_BENCH_SECONDS", "10"))
        # Interleaved pairs, so each panel run has a no-view run beside it.
        for rate_hz, pairs in ((500.0, REALTIME_PAIRS), (100.0, 1)):
            for _ in range(pairs):
                for label in ("no view", "live panel"):
                    panel = ProgressDisplay(_terminal())
                    watching: list[Subscriber] = [] if label == "no view" else [panel]
                    p99, worst, skipped = _lateness(folder, watching, seconds, rate_hz)
                    drawn = f", {panel.redraws} redraws" if watching else ""
                    results.append(
                        Result(
                            f"{rate_hz:g} Hz real time, {label}: lateness p99",
                            p99 * 1e6,
                            "µs",
                            f"max {worst * 1e6:.0f} µs, {skipped} of "
                            f"{round(seconds * rate_hz)} ticks skipped{drawn}",
                        )
                    )
    return results
