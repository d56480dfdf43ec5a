"""Closed-loop control over the emulated BLE link, across loop rates, connection intervals
and radio loss. ``python -m benchmarks ble`` (``DAQ_BENCH_BLE_S=60`` for longer trials).

The simulated limb runs the emulated firmware behind the emulated BLE link
(:mod:`daq.emulator.ble`: connection events, 247-byte ATT MTU, 6 packets per event); the
host runs ``svd-hanus`` on the figure eight through bleak with the emulated backend, on a
virtual clock, so each figure is the link's and not the machine's: the same on any CPU.
Each rate's baseline is the same firmware in memory (``MemoryTransport``: no link delay).
For each loop rate (50, 100, 200 Hz), connection interval (7.5, 15, 30, 50 ms) and loss
(none, 2 % of link-layer packets, each resent at the next event), one trial gives:

* the tracking error (yaw and pitch, the report's), beside the baseline's;
* the sense-to-command latency, p50 and p99 (the recording's ``link-timing``: how old the
  sample behind each command was when the command went out);
* the write wait, p50 and p99: how long each command then waited for the connection event
  that carried it to the limb (the emulator's figure; a real host cannot see it);
* stale ticks: the share of ticks whose read brought no new sample (the firmware streams
  telemetry at 100 Hz, so half of a 200 Hz loop's ticks are stale on any link);
* skipped ticks: a write that finds the central's queue full waits for room, so a loop
  that sends more commands than the events carry falls behind.

The table is printed and written as JSON to ``benchmarks/results/ble-<date>.json``
(``DAQ_BENCH_RESULTS`` names another folder).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import benchmarks
from benchmarks import Result

WRITES_ITS_OWN_RESULT = True
"""Its record (every cell's figures) is written by :func:`run`; see ``benchmarks/__main__``."""

RATES_HZ = (50.0, 100.0, 200.0)
INTERVALS_MS = (7.5, 15.0, 30.0, 50.0)
LOSSES = (0.0, 0.02)
SEED = 3


def _duration_s() -> float:
    return float(os.environ.get("DAQ_BENCH_BLE_S", "20"))


def trial(folder: Path, rate_hz: float, interval_ms: float | None, loss: float) -> dict[str, Any]:
    """One trial's report row, over the emulated BLE link or (``interval_ms`` None) the same
    firmware in memory, a link with no delay; with the BLE link's write waits."""
    import numpy as np

    import daq
    from daq.analysis.report import report_row
    from daq.core.clock import VirtualClock
    from daq.drivers.ble import BleDriver
    from daq.drivers.link import LinkDriver
    from daq.emulator.ble import EmulatedAir, EmulatedPeripheral
    from daq.emulator.firmware import LimbFirmware
    from daq.emulator.linklayer import LinkTiming
    from daq.emulator.memory import MemoryTransport
    from daq.trial.spec import TrialSpec, run_trial

    clock = VirtualClock(yield_every=1)  # the link runs at every tick's turn of the loop
    firmware = LimbFirmware(seed=SEED)
    waits = np.array([])
    if interval_ms is None:
        path = folder / f"memory-{rate_hz:g}.mcap"
        spec = TrialSpec(
            duration_s=_duration_s(), rate_hz=rate_hz, seed=SEED, label="in-memory-link"
        )
        driver = LinkDriver(MemoryTransport(firmware, clock), clock=clock)
        result = run_trial(spec, path, driver=driver, clock=clock)
    else:
        path = folder / f"ble-{rate_hz:g}-{interval_ms:g}-{loss:g}.mcap"
        timing = LinkTiming(interval_ms=interval_ms, loss_rate=loss, seed=SEED)
        limb = EmulatedPeripheral(firmware)
        client, scanner = EmulatedAir(limb, timing=timing, clock=clock).backends()
        ble = BleDriver(name=limb.name, client_backend=client, scanner_backend=scanner, clock=clock)
        spec = TrialSpec(
            duration_s=_duration_s(),
            rate_hz=rate_hz,
            seed=SEED,
            driver="ble",
            driver_options={
                "name": limb.name,
                "backend": "emulator",
                "emulated_link": timing.text(),
            },
        )
        result = run_trial(spec, path, driver=ble, clock=clock)
        assert limb.connection is not None
        waits = np.frombuffer(limb.connection.write_waits_s) * 1e3
    row = report_row(daq.load(path))
    row["ok"] = result.ok
    row["write_wait_p50_ms"], row["write_wait_p99_ms"] = (
        np.percentile(waits, [50, 99]) if waits.size else (0.0, 0.0)
    )
    return row


def measure() -> list[dict[str, Any]]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for rate in RATES_HZ:
            base = trial(folder, rate, None, 0.0)
            for interval in INTERVALS_MS:
                for loss in LOSSES:
                    row = trial(folder, rate, interval, loss)
                    rows.append(
                        {
                            "rate_hz": rate,
                            "interval_ms": interval,
                            "loss": loss,
                            "status": row["exit_status"],
                            "yaw_error_deg": row["yaw_error_deg"],
                            "pitch_error_deg": row["pitch_error_deg"],
                            "memory_yaw_error_deg": base["yaw_error_deg"],
                            "memory_pitch_error_deg": base["pitch_error_deg"],
                            "latency_p50_ms": row.get("latency_p50_ms"),
                            "latency_p99_ms": row.get("latency_p99_ms"),
                            "write_wait_p50_ms": float(row["write_wait_p50_ms"]),
                            "write_wait_p99_ms": float(row["write_wait_p99_ms"]),
                            "stale_share": row.get("stale_ticks", 0.0) / max(row["samples"], 1),
                            "memory_stale_share": base.get("stale_ticks", 0.0)
                            / max(base["samples"], 1),
                            "lost_frames": (row.get("link") or {}).get("lost_frames"),
                            "overruns": row["overruns"],
                        }
                    )
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    """The figures as a markdown table."""
    lines = [
        "| rate Hz | interval ms | loss | yaw / pitch error deg (no link) "
        "| sense-to-command p50 / p99 ms | write wait p50 / p99 ms | stale ticks (no link) "
        "| lost frames | skipped ticks | status |",
        "|---:|---:|---:|---|---|---|---|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['rate_hz']:g} | {r['interval_ms']:g} | {r['loss']:.0%} "
            f"| {r['yaw_error_deg']:.2f} / {r['pitch_error_deg']:.2f} "
            f"({r['memory_yaw_error_deg']:.2f} / {r['memory_pitch_error_deg']:.2f}) "
            f"| {r['latency_p50_ms']:.1f} / {r['latency_p99_ms']:.1f} "
            f"| {r['write_wait_p50_ms']:.1f} / {r['write_wait_p99_ms']:.1f} "
            f"| {r['stale_share']:.0%} ({r['memory_stale_share']:.0%}) "
            f"| {r['lost_frames']} | {r['overruns']} | {r['status']} |"
        )
    return "\n".join(lines)


def run() -> list[Result]:
    ran_at = benchmarks.commit()
    rows = measure()
    print(table(rows))
    benchmarks.write_result("ble", {"trial_s": _duration_s(), "rows": rows}, ran_at=ran_at)
    results = []
    for r in rows:
        where = f"{r['rate_hz']:g} Hz, {r['interval_ms']:g} ms, loss {r['loss']:.0%}"
        results.append(Result(f"latency p99, {where}", r["latency_p99_ms"], "ms"))
    return results
