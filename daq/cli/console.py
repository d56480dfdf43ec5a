"""What a person sees during and after a trial: a live view on stderr, a summary after.

During a trial (:class:`ProgressDisplay`, a :class:`~daq.core.views.View`):

* **on a terminal**, a rich panel redrawn at most ten times a second: reference, measurement
  and error per axis, both PWM duties, saturation, the limits in force, lateness and
  overruns, the link's counts (for a serial or BLE limb) and the trial time left;
* **off a terminal** (a log file, CI), a start line, then one progress line every five
  seconds of wall time, then an end line. A simulated trial runs flat out and is often over
  within five seconds: it prints just its start and end lines.

Drawing is off the tick's path: ``sample`` only keeps the latest sample and three counts;
the redraw (or the next line) is the view's idle work (:meth:`ProgressDisplay.idle`), which
the trial's clock runs between ticks, on the loop's own thread, when it fits before the next
deadline (:class:`~daq.core.clock.IdleWork`). A redraw that raises is the view guard's
(:class:`~daq.core.views.ViewGroup`): it records the failure and drops the view.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING, Any, ClassVar

from rich.console import Console

from daq.core.samples import LimitFlag, Outcome, TickSample
from daq.core.views import View

if TYPE_CHECKING:
    from rich.console import RenderableType
    from rich.live import Live

log = logging.getLogger(__name__)

stderr = Console(stderr=True)
stdout = Console()

LINK_KINDS = {"frame": "bad frames", "limb-rx-error": "limb rx errors", "link": "link warnings"}
"""The link driver's events the view counts while the trial runs (its full frame counters
come in one ``link-stats`` event when it closes)."""

BAR_WIDTH = 40

PRINTED_KINDS = ("safety", "link")
"""Events worth a line of their own above the panel (or a warning off a terminal)."""


class ProgressDisplay(View):
    """The live view of a trial on ``console`` (see the module's doc).

    ``refresh_per_second`` bounds the panel's redraws and ``line_every_s`` spaces the
    progress lines off a terminal, in wall time; ``auto_refresh=False`` asks for no idle
    time and leaves the drawing to whoever calls :meth:`refresh`.
    """

    name: ClassVar[str] = "live view"

    def __init__(
        self,
        console: Console = stderr,
        *,
        refresh_per_second: float = 10.0,
        line_every_s: float = 5.0,
        auto_refresh: bool = True,
    ) -> None:
        self.console = console
        self.refresh_per_second = refresh_per_second
        self.line_every_s = line_every_s
        self.auto_refresh = auto_refresh
        self.redraws = 0
        """Panels drawn or progress lines written so far."""
        self._label = ""
        self._duration_s = math.nan
        self._has_link = False
        self._latest: tuple[TickSample, int] | None = None
        """The latest sample with the count of samples up to it."""
        self._samples = 0
        self._saturated = 0
        self._max_lateness_s = 0.0
        self._base: TickSample | None = None  # the first sample a redraw saw
        self._link_counts = dict.fromkeys(LINK_KINDS, 0)
        self._last_link = ""
        self._device = ""
        self._live: Live | None = None
        self.idle_every_s: float | None = None
        self._wall_start = 0.0

    # -- the subscriber -------------------------------------------------------------------
    def start(self, info: dict[str, Any]) -> None:
        spec = info["spec"]
        self._label = f"{spec['controller']} · {spec['reference']} · {spec['driver']}"
        self._duration_s = float(info["loop"]["duration_s"])
        self._has_link = "transport" in info.get("driver", {})
        self._wall_start = time.monotonic()
        if self.console.is_terminal:
            from rich.live import Live

            self._live = Live(
                console=self.console,
                auto_refresh=False,  # redrawn in the loop's idle time, never by rich's thread
                transient=True,
                get_renderable=self.render,
            )
            self._live.start(refresh=True)
            interval = 1.0 / self.refresh_per_second
        else:
            log.info("running %s for %g s", self._label, self._duration_s)
            interval = self.line_every_s
        self.idle_every_s = interval if self.auto_refresh else None

    def sample(self, sample: TickSample) -> None:
        # The tick's path: keep the sample and three counts, draw nothing.
        self._samples += 1
        self._latest = (sample, self._samples)
        self._saturated += sample.saturated
        if sample.lateness_s > self._max_lateness_s:
            self._max_lateness_s = sample.lateness_s

    def event(self, time_s: float, kind: str, message: str) -> None:
        if kind in self._link_counts:
            self._link_counts[kind] += 1
            self._last_link = message
        elif kind == "device":
            self._device = message
        if kind not in PRINTED_KINDS:
            return
        if self._live is not None:  # above the panel, which logging would tear
            self.console.print(f"[yellow]{kind}[/] at {time_s:.2f} s: {message}", highlight=False)
        else:
            log.warning("%s at %.2f s: %s", kind, time_s, message)

    def stop(self, outcome: Outcome) -> None:
        live, self._live = self._live, None
        if live is not None:
            live.stop()
        else:
            log.info(
                "%s: %s at %.1f of %g s (%.1f s of wall time)",
                outcome.exit_status,
                outcome.reason,
                outcome.end_time_s,
                self._duration_s,
                time.monotonic() - self._wall_start,
            )

    def close(self) -> None:
        live, self._live = self._live, None
        if live is not None:
            try:
                live.stop()
            except Exception as exc:  # the terminal may be what failed
                log.debug("could not stop the live panel: %s", exc)

    # -- drawing, off the tick's path -----------------------------------------------------
    def idle(self) -> None:
        self.refresh()

    def refresh(self) -> None:
        """Redraw the panel, or write a progress line off a terminal."""
        if self._live is not None:
            self._live.refresh()
        elif self._latest is not None:
            log.info("%s", self.progress_line())
        else:
            return  # no tick yet: no line to write
        self.redraws += 1

    def _state(self, s: TickSample, samples: int) -> dict[str, Any]:
        """The figures both the panel and the progress line show: from sample ``s``, the
        ``samples``-th of the trial."""
        if self._base is None:
            self._base = s
        base = self._base
        ticks_between = s.tick - base.tick
        return {
            "t": s.time_s,
            "left": max(self._duration_s - s.time_s, 0.0),
            "error_yaw": s.yaw_deg - s.reference_yaw_deg,
            "error_pitch": s.pitch_deg - s.reference_pitch_deg,
            "saturated": self._saturated / samples,
            "overruns": s.tick + 1 - samples,
            "fresh": (s.sensor_sequence - base.sensor_sequence) / ticks_between
            if ticks_between > 0
            else math.nan,
        }

    def progress_line(self) -> str:
        """One line of progress, as written off a terminal."""
        latest = self._latest
        if latest is None:
            return f"{self._label}: waiting for the first tick"
        s, samples = latest
        state = self._state(s, samples)
        return (
            f"{state['t']:.1f}/{self._duration_s:g} s: error yaw {state['error_yaw']:+.1f}° "
            f"pitch {state['error_pitch']:+.1f}°, PWM {s.u1:+.2f} {s.u2:+.2f}, "
            f"saturated {100 * state['saturated']:.0f} %, overruns {state['overruns']}, "
            f"worst lateness {1e3 * self._max_lateness_s:.1f} ms"
            + (f", {self._link_line()}" if self._has_link else "")
        )

    def _link_line(self) -> str:
        return ", ".join(f"{LINK_KINDS[kind]} {n}" for kind, n in self._link_counts.items())

    def render(self) -> RenderableType:
        """The panel as it stands (what the live display redraws): plain aligned lines under
        a title line. rich's tables cost several milliseconds a redraw, and a box around the
        lines 0.2 ms more (0.49 against 0.30 ms): at 500 Hz only the box-less lines fit
        in the time a tick leaves free."""
        from rich.text import Text

        latest = self._latest
        if latest is None:
            return self._waiting()
        s, samples = latest
        state = self._state(s, samples)
        done = min(s.time_s, self._duration_s) / self._duration_s
        filled = round(done * BAR_WIDTH)
        text = Text(no_wrap=True, overflow="crop")  # wrapping is most of a redraw's cost
        text.append(self._label, style="bold")
        text.append(
            f"  {s.time_s:.1f} / {self._duration_s:g} s · {state['left']:.1f} s left\n",
            style="dim",
        )
        text.append("━" * filled, style="green")
        text.append("━" * (BAR_WIDTH - filled), style="grey23")
        text.append(f" {100 * done:3.0f} %\n")
        text.append(f"{'':8} {'reference':>10} {'measured':>10} {'error':>9}\n", style="dim")
        for axis, reference, measured, error in (
            ("yaw", s.reference_yaw_deg, s.yaw_deg, state["error_yaw"]),
            ("pitch", s.reference_pitch_deg, s.pitch_deg, state["error_pitch"]),
        ):
            text.append(f"{axis:<8} {reference:>+9.1f}° {measured:>+9.1f}° ")
            text.append(f"{error:>+8.1f}°\n", style="bold")
        limits = [
            name
            for flag, name in (
                (LimitFlag.INPUT_LIMIT, "input limit"),
                (LimitFlag.THERMAL, "thermal"),
            )
            if s.limit_flags & flag
        ]
        lines = [
            f"PWM      u1 {s.u1:+.2f}  u2 {s.u2:+.2f}  "
            f"(controller {s.u1_unsaturated:+.2f} {s.u2_unsaturated:+.2f})",
            f"limits   saturated {100 * state['saturated']:.1f} % of ticks"
            + (" · now" if s.saturated else "")
            + (f" · {', '.join(limits)}" if limits else ""),
            f"timing   lateness {1e3 * s.lateness_s:.2f} ms · worst "
            f"{1e3 * self._max_lateness_s:.2f} ms · overruns {state['overruns']}",
        ]
        if self._has_link:
            fresh = state["fresh"]
            lines.append(
                f"link     {self._link_line()}"
                + (
                    ""
                    if math.isnan(fresh)
                    else f" · new sensor data on {100 * fresh:.0f} % of ticks"
                )
            )
            if self._last_link:
                lines.append(f"         last: {self._last_link}")
            if self._device:
                lines.append(f"device   {self._device}")
        text.append("\n".join(lines))
        return text

    def _waiting(self) -> RenderableType:
        """The panel before the first tick: the same lines, no figures yet. Its draw, right
        after ``start``, is what the first redraws are budgeted by (see ``View.idle``), so
        it costs about what they will."""
        from rich.text import Text

        blank = "–"
        text = Text(no_wrap=True, overflow="crop")
        text.append(self._label, style="bold")
        text.append("  waiting for the first tick\n", style="dim")
        text.append("━" * BAR_WIDTH, style="grey23")
        text.append("   0 %\n")
        text.append(f"{'':8} {'reference':>10} {'measured':>10} {'error':>9}\n", style="dim")
        for axis in ("yaw", "pitch"):
            text.append(f"{axis:<8} {blank:>10} {blank:>10} ")
            text.append(f"{blank:>9}\n", style="bold")
        lines = [
            f"PWM      u1 {blank}  u2 {blank}  (controller {blank} {blank})",
            f"limits   saturated {blank} % of ticks",
            f"timing   lateness {blank} ms · worst {blank} ms · overruns {blank}",
            *([f"link     {self._link_line()}"] if self._has_link else []),
        ]
        text.append("\n".join(lines))
        return text


def summary_lines(row: dict[str, Any]) -> list[str]:
    """The run summary as aligned ``key  value`` lines (never truncated: paths stay whole)."""

    def deg(value: float | None) -> str:
        if value is None or math.isnan(value):
            return "n/a"
        return f"{value:.2f} deg" if abs(value) < 1e6 else f"{value:.3g} deg"

    def percent(share: float | None) -> str:
        return "n/a" if share is None or math.isnan(share) else f"{100 * share:.1f} % of ticks"

    metric = "mean abs error" if row["metric"] == "trajectory" else "step error"
    gains = "" if row["kp"] is None else f", kp {row['kp']:g}, ki {row['ki']:g}"  # not open loop
    pairs = [
        ("recording", row["recording"]),
        ("trial", f"{row['controller']} on {row['reference']}{gains}"),
        ("samples", f"{row['samples']} over {row['duration_s']:g} s"),
        (metric, f"yaw {deg(row['yaw_error_deg'])}, pitch {deg(row['pitch_error_deg'])}"),
        ("saturated", percent(row["saturation_share"])),
        ("overruns", str(row["overruns"])),
    ]
    if row.get("stalls"):
        longest = 1e3 * row.get("longest_stall_s", 0.0)
        pairs.append(("stalls", f"{row['stalls']}, the longest {longest:.0f} ms"))
    link = row.get("link")
    if link:
        pairs.append(("link", ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in link.items())))
    reason = row.get("reason")
    status = row["exit_status"]
    if reason and reason != "completed":
        status = reason if reason.startswith(status) else f"{status}: {reason}"
    pairs.append(("exit status", status))
    if "replay" in row:
        pairs.append(("replay", row["replay"]["summary"]))
    return [f"{key:<15} {value}" for key, value in pairs]


class RichLineHandler(logging.Handler):
    """Log records as single lines through rich: ``warning: …`` in colour on a terminal,
    plain text otherwise, never wrapped (a path in a message stays whole and greppable).
    rich's own ``RichHandler`` lays records out in a table that wraps at the console width."""

    STYLES: ClassVar[dict[str, str]] = {
        "warning": "yellow",
        "error": "bold red",
        "critical": "bold red",
        "debug": "dim",
    }

    def __init__(self, *, show_source: bool = False) -> None:
        super().__init__()
        self.show_source = show_source

    def emit(self, record: logging.LogRecord) -> None:
        from rich.text import Text

        try:
            level = record.levelname.lower()
            line = Text()
            if record.levelno >= logging.WARNING:
                line.append(f"{level}: ", style=self.STYLES.get(level, ""))
            line.append(
                record.getMessage(), style=self.STYLES.get(level, "") if level == "debug" else ""
            )
            if self.show_source:
                line.append(f"  ({record.name}:{record.lineno})", style="dim")
            # A console per record: it writes to whatever sys.stderr is now (pytest swaps it).
            Console(stderr=True, soft_wrap=True, highlight=False).print(line)
        except Exception:
            self.handleError(record)


def setup_logging(verbose: int = 0) -> None:
    """The ``daq`` loggers to stderr through rich: status (INFO) by default, DEBUG with
    ``-v``, every library's DEBUG too with ``-vv``. Idempotent: a second call replaces the
    handler rather than adding one."""
    logger = logging.getLogger("daq")
    for old in [h for h in logger.handlers if isinstance(h, RichLineHandler)]:
        logger.removeHandler(old)
    logger.addHandler(RichLineHandler(show_source=verbose > 0))
    logger.setLevel(logging.DEBUG if verbose else logging.INFO)
    logger.propagate = False
    root = logging.getLogger()
    if verbose > 1:
        root.setLevel(logging.DEBUG)
        if not any(isinstance(h, RichLineHandler) for h in root.handlers):
            root.addHandler(RichLineHandler(show_source=True))
