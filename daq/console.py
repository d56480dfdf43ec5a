"""What a person sees during and after a trial: live progress on stderr, a summary after."""

from __future__ import annotations

import logging
import math
import time
from typing import Any, ClassVar

from rich.console import Console
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from daq.samples import Outcome, TickSample

log = logging.getLogger(__name__)

stderr = Console(stderr=True)
stdout = Console()


class ProgressDisplay:
    """A subscriber drawing a progress bar with the live error, at most ten times a second."""

    def __init__(self, console: Console = stderr, *, refresh_s: float = 0.1) -> None:
        self.console = console
        self.refresh_s = refresh_s
        self._progress: Progress | None = None
        self._task = TaskID(0)
        self._last = 0.0

    def start(self, info: dict[str, Any]) -> None:
        duration = float(info["loop"]["duration_s"])
        spec = info["spec"]
        label = f"{spec['controller']} · {spec['reference']} · {spec['driver']}"
        if not self.console.is_terminal:
            log.info("running %s for %g s", label, duration)
            return
        self._progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.completed:>6.1f}/{task.total:g} s"),
            TextColumn("{task.fields[error]}"),
            TimeElapsedColumn(),
            console=self.console,
            transient=True,
        )
        self._task = self._progress.add_task(label, total=duration, error="")
        self._progress.start()

    def sample(self, sample: TickSample) -> None:
        if self._progress is None:
            return
        now = time.monotonic()
        if now - self._last < self.refresh_s:
            return
        self._last = now
        yaw = abs(sample.yaw_deg - sample.reference_yaw_deg)
        pitch = abs(sample.pitch_deg - sample.reference_pitch_deg)
        error = f"|e| yaw {yaw:5.1f}° pitch {pitch:5.1f}°"
        self._progress.update(self._task, completed=sample.time_s, error=error)

    def event(self, time_s: float, kind: str, message: str) -> None:
        if kind not in ("safety", "link"):
            return
        if self._progress is not None:  # above the live bar, which logging would tear
            self.console.print(f"[yellow]{kind}[/] at {time_s:.2f} s: {message}", highlight=False)
        else:
            log.warning("%s at %.2f s: %s", kind, time_s, message)

    def stop(self, outcome: Outcome) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


def summary_lines(row: dict[str, Any]) -> list[str]:
    """The run summary as aligned ``key  value`` lines (never truncated: paths stay whole)."""

    def deg(value: float | None) -> str:
        return "n/a" if value is None or math.isnan(value) else f"{value:.2f} deg"

    def percent(share: float | None) -> str:
        return "n/a" if share is None or math.isnan(share) else f"{100 * share:.1f} % of ticks"

    metric = "mean abs error" if row["metric"] == "trajectory" else "step error"
    pairs = [
        ("recording", row["recording"]),
        ("trial", f"{row['controller']} on {row['reference']}, kp {row['kp']:g}, ki {row['ki']:g}"),
        ("samples", f"{row['samples']} over {row['duration_s']:g} s"),
        (metric, f"yaw {deg(row['yaw_error_deg'])}, pitch {deg(row['pitch_error_deg'])}"),
        ("saturated", percent(row["saturation_share"])),
        ("overruns", str(row["overruns"])),
    ]
    link = row.get("link")
    if link:
        pairs.append(("link", ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in link.items())))
    reason = row.get("reason")
    status = row["exit_status"]
    if reason and reason != "completed":
        status = f"{status}: {reason}"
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
