"""The live view: on a terminal a panel of the trial's latest state, off one progress lines;
drawing happens on the view's own schedule, never in ``sample``. Synthetic samples and
``auto_refresh=False`` (the test draws), so nothing here depends on real time."""

from __future__ import annotations

import logging
from io import StringIO
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console

import daq
from daq.cli.console import ProgressDisplay
from daq.core.samples import LimitFlag, Outcome, TickSample
from daq.trial.spec import TrialSpec, run_trial

DURATION_S = 60.0


def info(driver: dict[str, Any] | None = None) -> dict[str, Any]:
    return {
        "spec": {"controller": "svd-hanus", "reference": "figure8", "driver": "serial"},
        "loop": {"duration_s": DURATION_S},
        "driver": driver if driver is not None else {"name": "sim"},
    }


def tick(
    k: int, *, tick: int | None = None, saturated: bool = False, lateness_s: float = 1e-4
) -> TickSample:
    """Tick ``k`` of a limb lagging its reference: yaw 2° short, pitch 1.5° beyond."""
    t = k / 100
    return TickSample(
        tick=k if tick is None else tick,
        time_s=t,
        lateness_s=lateness_s,
        reference_yaw_deg=30.0,
        reference_pitch_deg=-20.0,
        yaw_deg=28.0,
        pitch_deg=-21.5,
        sensor_time_s=t,
        sensor_sequence=k // 2,  # new sensor data every other tick
        u1_unsaturated=1.3,
        u2_unsaturated=-0.4,
        u1=1.0,
        u2=-0.31,
        saturated=saturated,
        limit_flags=int(LimitFlag.INPUT_LIMIT),
    )


def terminal() -> Console:
    return Console(file=StringIO(), force_terminal=True, width=100, color_system=None)


def as_text(view: ProgressDisplay) -> str:
    out = Console(file=StringIO(), width=100, record=True)
    out.print(view.render())
    return out.export_text()


def feed(view: ProgressDisplay, n: int, *, gap_after: int | None = None, gap: int = 0) -> None:
    for k in range(n):
        skipped = gap if gap_after is not None and k > gap_after else 0
        view.sample(tick(k, tick=k + skipped, saturated=k % 4 == 0, lateness_s=1e-4 * (k % 7)))


def test_the_panel_shows_the_trials_latest_state() -> None:
    view = ProgressDisplay(terminal(), auto_refresh=False)
    view.start(info())
    feed(view, 1200, gap_after=600, gap=3)  # three ticks skipped once: three overruns
    text = as_text(view)
    view.stop(Outcome("success", "completed", 1200, 3, 6e-4, 11.99))
    assert "svd-hanus · figure8 · serial" in text
    yaw, pitch = (line.split() for line in text.splitlines() if "yaw" in line or "pitch" in line)
    assert yaw == ["yaw", "+30.0°", "+28.0°", "-2.0°"]  # reference, measured, error
    assert pitch == ["pitch", "-20.0°", "-21.5°", "-1.5°"]
    assert "u1 +1.00  u2 -0.31  (controller +1.30 -0.40)" in text
    assert "saturated 25.0 % of ticks · input limit" in text
    assert "overruns 3" in text
    assert "lateness 0.20 ms · worst 0.60 ms" in text  # tick 1199: 1199 % 7 = 2
    last = 1199 / 100
    assert f"{last:.1f} / 60 s · {DURATION_S - last:.1f} s left" in text
    assert f"{100 * last / DURATION_S:3.0f} %" in text
    assert "link" not in text  # the simulated limb has no link to report on


def test_a_link_driver_adds_its_counts_and_the_sensors_freshness() -> None:
    view = ProgressDisplay(terminal(), auto_refresh=False)
    view.start(info({"name": "serial", "transport": {"port": "/dev/ttyACM0"}}))
    view.sample(tick(0))
    view.render()  # the first redraw: freshness counts from here
    view.event(0.5, "frame", "bad CRC in frame 17")
    view.event(0.6, "frame", "bad CRC in frame 18")
    view.event(0.7, "limb-rx-error", "the limb received a bad frame from the host")
    view.event(0.1, "device", "limb firmware 1.2, round trip 3.4 ms")
    for k in range(1, 101):
        view.sample(tick(k))
    text = as_text(view)
    view.stop(Outcome("success", "completed", 101, 0, 0.0, 1.0))
    assert "bad frames 2, limb rx errors 1, link warnings 0" in text
    assert "new sensor data on 50 % of ticks" in text
    assert "last: the limb received a bad frame from the host" in text
    assert "device   limb firmware 1.2, round trip 3.4 ms" in text


def test_sample_draws_nothing_the_redraw_does() -> None:
    console = terminal()
    view = ProgressDisplay(console, auto_refresh=False)
    view.start(info())
    assert isinstance(console.file, StringIO)
    before = console.file.getvalue()
    feed(view, 5000)
    assert console.file.getvalue() == before  # no drawing on the tick's path
    view.refresh()
    drawn = console.file.getvalue()[len(before) :]
    assert "+28.0°" in drawn and "49.99 / 60 s" not in drawn and "50.0 / 60 s" in drawn
    assert view.redraws == 1
    view.stop(Outcome("success", "completed", 5000, 0, 0.0, 49.99))


def test_off_a_terminal_it_writes_a_start_line_progress_lines_and_an_end_line(
    caplog: pytest.LogCaptureFixture,
) -> None:
    drawn = StringIO()
    view = ProgressDisplay(Console(file=drawn, force_terminal=False), auto_refresh=False)
    with caplog.at_level(logging.INFO, logger="daq.cli.console"):
        view.start(info())
        feed(view, 1000)
        view.refresh()  # what the idle work does every five seconds
        view.stop(Outcome("abort", "angle limit", 1000, 0, 6e-4, 9.99))
    lines = [r.getMessage() for r in caplog.records if r.name == "daq.cli.console"]
    assert len(lines) == 3, lines
    assert lines[0] == "running svd-hanus · figure8 · serial for 60 s"
    assert lines[1].startswith("10.0/60 s: error yaw -2.0° pitch -1.5°, PWM +1.00 -0.31")
    assert "saturated 25 %, overruns 0, worst lateness 0.6 ms" in lines[1]
    assert lines[2].startswith("abort: angle limit at 10.0 of 60 s")
    assert drawn.getvalue() == ""  # nothing drawn off a terminal


def test_trouble_is_printed_above_the_panel() -> None:
    console = terminal()
    view = ProgressDisplay(console, auto_refresh=False)
    view.start(info())
    view.event(3.25, "safety", "yaw beyond 150°")
    view.event(3.3, "frame", "bad CRC")  # counted, not printed: there can be thousands
    view.stop(Outcome("abort", "yaw beyond 150°", 325, 0, 0.0, 3.25))
    assert isinstance(console.file, StringIO)
    out = console.file.getvalue()
    assert "safety at 3.25 s: yaw beyond 150°" in out and "bad CRC" not in out


def test_a_trial_runs_with_the_panel_and_its_recording_is_whole(tmp_path: Path) -> None:
    console = terminal()
    view = ProgressDisplay(console, auto_refresh=False)
    path = tmp_path / "t.mcap"
    result = run_trial(TrialSpec(duration_s=2.0), path, subscribers=[view])
    assert result.ok
    assert len(daq.load(path)) == 200
    assert isinstance(console.file, StringIO)
    assert "svd-hanus · figure8 · sim" in console.file.getvalue()  # drawn when it started


def test_before_the_first_tick_the_panel_has_its_lines_without_figures() -> None:
    """What is drawn right after start is what the first redraws are budgeted by: the same
    lines as the panel with a tick in it, so it costs about what they will."""
    view = ProgressDisplay(terminal(), auto_refresh=False)
    view.start(info())
    waiting = as_text(view).splitlines()
    view.sample(tick(0))
    drawn = as_text(view).splitlines()
    view.stop(Outcome("success", "completed", 1, 0, 0.0, 0.0))
    assert len(waiting) == len(drawn)
    assert "waiting for the first tick" in waiting[0]  # the title line
    assert not any("°" in line for line in waiting)  # no figures yet
    assert [line.split()[0] for line in waiting[1:]] == [line.split()[0] for line in drawn[1:]]
