"""``daq report``: one row per recording, in the format asked for.

A recording that cannot be read does not stop the others: :func:`read_reports` reports the
readable ones and lists the rest with their reasons, and the CLI exits non-zero after
printing the table.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from daq.analysis.compare import (
    RANKED_BY,
    REJECTION_RANKED_BY,
    SPREAD,
    Comparison,
    comparison_fields,
)
from daq.analysis.listing import MISSING, ManifestReader, find_recordings, listed_recordings
from daq.analysis.metrics import SETTLING_BAND, STEADY_WINDOW_S, summary
from daq.core.errors import DaqError, RecordingError
from daq.recording.reader import load

if TYPE_CHECKING:
    import pandas as pd
    from rich.table import Table

FORMATS = ("table", "csv", "markdown", "json")


def _shown_as(path: Path, given: Iterable[Path]) -> str:
    """A recording's path relative to the folder named (``daq report runs`` shows
    ``runs/a/x.mcap`` as ``a/x.mcap``); a recording named itself shows as given."""
    for root in given:
        if root.is_dir() and path.is_relative_to(root):
            return str(path.relative_to(root))
    return str(path)


LINK_COUNTERS = ("tx_frames", "rx_frames", "bad_frames", "lost_frames")


def link_stats(events: Iterable[dict[str, Any]]) -> dict[str, int] | None:
    """The link driver's closing counters (its last ``link-stats`` event); None for drivers
    with no link (sim, replay, imported logs)."""
    message = None
    for event in events:
        if event.get("kind") == "link-stats":
            message = str(event.get("message", ""))
    if message is None:
        return None
    counts = {key: int(value) for key, value in re.findall(r"(\w+)=(\d+)", message)}
    return {key: counts[key] for key in LINK_COUNTERS if key in counts}


LINK_TIMING = ("latency_p50_ms", "latency_p99_ms", "samples_per_tick", "stale_ticks")
"""A row's keys from the link driver's ``link-timing`` event, named as there."""


def link_timing(events: Iterable[dict[str, Any]]) -> dict[str, float]:
    """What the ticks saw of the link (its last ``link-timing`` event): sense-to-command
    latency, new samples per tick, ticks with none; empty for drivers with no link."""
    message = None
    for event in events:
        if event.get("kind") == "link-timing":
            message = str(event.get("message", ""))
    if message is None:
        return {}
    figures = dict(re.findall(r"(\w+)=([-+.\w]+)", message))
    return {key: float(figures[key]) for key in LINK_TIMING if key in figures}


def report_row(frame: pd.DataFrame) -> dict[str, Any]:
    """A recording's row: :func:`daq.analysis.metrics.summary`, plus why it ended (``reason``) and,
    for a link driver, its frame counters (``link``) and what its ticks saw of it
    (:data:`LINK_TIMING`)."""
    row = summary(frame)
    outcome = frame.attrs.get("outcome") or {}
    row["reason"] = outcome.get("reason", "cut short: no outcome recorded")
    events = frame.attrs.get("events", [])
    row["link"] = link_stats(events)
    row.update(link_timing(events))
    if row["exit_status"] == "abort" and str(row["reason"]).startswith("interrupted"):
        row["exit_status"] = "interrupted"  # the loop records Ctrl-C as an abort; not a safety stop
    if row["controller"] == "open-loop":
        row["kp"] = row["ki"] = None  # recorded, but an open loop has no gains
    row["stalls"] = int(outcome.get("stalls", 0))
    row["longest_stall_s"] = float(outcome.get("longest_stall_s", 0.0))
    return row


def row_warnings(row: dict[str, Any]) -> list[str]:
    """What a report row says that its numbers alone do not."""
    found = []
    amplitude = row.get("amplitude_deg")
    if row.get("metric") == "step" and amplitude:
        for axis in ("yaw", "pitch"):
            error = row.get(f"{axis}_error_deg")
            if error is not None and not math.isnan(error) and error > abs(amplitude):
                found.append(
                    f"{row['recording']}: {axis} went the opposite way: its step error "
                    f"{error:.1f} deg exceeds the {abs(amplitude):g} deg step "
                    "(a wrong sign or axis convention?)"
                )
    if row.get("stalls"):
        found.append(
            f"{row['recording']}: the host stalled {row['stalls']} time(s), the longest "
            f"{1e3 * row.get('longest_stall_s', 0.0):.0f} ms without a new command"
        )
    link = row.get("link") or {}
    if link.get("bad_frames") or link.get("lost_frames"):
        found.append(
            f"{row['recording']}: the link had {link.get('bad_frames', 0)} bad and "
            f"{link.get('lost_frames', 0)} lost frames"
        )
    return found


def coverage_warnings(row: dict[str, Any]) -> list[str]:
    """For a recording reported later: a trial too short for the number it was run for
    (``daq run`` says so before it starts)."""
    found = []
    errors = [row.get("yaw_error_deg"), row.get("pitch_error_deg")]
    if row.get("metric") == "step" and all(e is None or math.isnan(e) for e in errors):
        found.append(f"{row['recording']}: no step error: the trial ended before its hold window")
    period, duration = row.get("period_s"), row.get("duration_s")
    if (
        row.get("reference") == "paper"
        and period is not None
        and duration is not None
        and not math.isnan(period)
        and duration < period
    ):
        found.append(
            f"{row['recording']}: ended at {duration:g} s, before its paper trajectory's "
            f"{period:g} s: not comparable to the paper's"
        )
    return found


@dataclass(frozen=True)
class Unreadable:
    path: Path
    reason: str


def comparison_row(frame: pd.DataFrame) -> dict[str, Any]:
    """A recording's row for ``daq report --compare``: its report row, its group and the
    numbers compared (:func:`daq.analysis.compare.comparison_fields`)."""
    return report_row(frame) | comparison_fields(frame)


def read_reports(
    paths: Iterable[Path],
    row: Callable[[pd.DataFrame], dict[str, Any]] = report_row,
    *,
    manifest: ManifestReader | None = None,
) -> tuple[pd.DataFrame, list[Unreadable]]:
    """A row per readable recording (``row`` makes it), and the unreadable ones with their
    reasons. With ``manifest``, a campaign folder's recordings are its runs, in the order of
    :func:`listed_recordings`, each row with its ``run``, ``label`` and ``seed``."""
    import pandas as pd

    given = list(paths)
    rows, unreadable = [], []
    for listed in listed_recordings(given, manifest):
        path = listed.path
        if listed.run is not None and not path.exists():
            unreadable.append(Unreadable(path, f"run {listed.run} ({listed.label}): {MISSING}"))
            continue
        try:
            entry = row(load(path))
        except DaqError as exc:
            problem = exc.problem if isinstance(exc, RecordingError) else str(exc)
            unreadable.append(Unreadable(path, problem))
            continue
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            # Readable MCAP, but metadata this version cannot make sense of.
            unreadable.append(
                Unreadable(path, f"cannot be summarised ({type(exc).__name__}: {exc})")
            )
            continue
        entry["recording"] = _shown_as(path, given)
        if listed.run is not None:
            entry |= {"run": listed.run, "label": listed.label, "seed": listed.seed}
        rows.append(entry)
    return pd.DataFrame(rows), unreadable


def report_frame(paths: Iterable[Path]) -> pd.DataFrame:
    """A row per recording; the first unreadable one is an error."""
    frame, unreadable = read_reports(paths)
    if unreadable:
        raise RecordingError(unreadable[0].path, unreadable[0].reason)
    return frame


@dataclass(frozen=True)
class Column:
    """How a report column is shown to people: heading, format and alignment."""

    heading: str
    pattern: str = "{}"
    numeric: bool = False


SUMMARY_COLUMNS: dict[str, Column] = {
    # A campaign's only (from its manifest): columns that no row has are left out.
    "run": Column("run", "{:.0f}", True),
    "label": Column("label"),
    "recording": Column("recording"),
    "controller": Column("controller"),
    "kp": Column("kp", "{:g}", True),
    "ki": Column("ki", "{:g}", True),
    "seed": Column("seed", "{:.0f}", True),
    "reference": Column("reference"),
    "duration_s": Column("dur s", "{:.1f}", True),
    "metric": Column("metric"),
    "yaw_error_deg": Column("yaw deg", "{:.2f}", True),
    "pitch_error_deg": Column("pitch deg", "{:.2f}", True),
    "samples": Column("samples", "{}", True),
    "saturation_share": Column("sat %", "{:.1f}", True),
    "u1_duty": Column("u1 duty", "{:.2f}", True),
    "u2_duty": Column("u2 duty", "{:.2f}", True),
    "overruns": Column("overruns", "{}", True),
    # A link driver's only: columns that no row has are left out.
    "latency_p50_ms": Column("lat p50 ms", "{:.1f}", True),
    "latency_p99_ms": Column("lat p99 ms", "{:.1f}", True),
    "stale_ticks": Column("stale", "{:.0f}", True),
    "exit_status": Column("status"),
}

PAPER_COLUMNS: dict[str, Column] = {
    "table": Column("table"),
    "controller": Column("controller"),
    "kp": Column("kp", "{:g}", True),
    "duration_s": Column("dur s", "{:g}", True),
    "yaw_ours_deg": Column("yaw ours", "{:.2f}", True),
    "yaw_paper_deg": Column("yaw paper", "{:.2f}", True),
    "yaw_diff_deg": Column("yaw diff", "{:+.2f}", True),
    "pitch_ours_deg": Column("pitch ours", "{:.2f}", True),
    "pitch_paper_deg": Column("pitch paper", "{:.2f}", True),
    "pitch_diff_deg": Column("pitch diff", "{:+.2f}", True),
    "recording": Column("recording"),
}


LARGEST_FIXED = 1e6
"""Numbers this large or larger are shown in scientific notation, never as 300 digits."""


def _cell(key: str, value: object, column: Column) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if key == "saturation_share":
        value = 100 * float(value)  # type: ignore[arg-type]
    if isinstance(value, float) and not abs(value) < LARGEST_FIXED:
        return f"{value:{'+' if '+' in column.pattern else ''}.3g}"
    return column.pattern.format(value)


def jsonable(value: Any) -> Any:
    """``value`` with every NaN replaced by None, so that it is valid JSON."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {key: jsonable(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(item) for item in value]
    return value


def render(
    frame: pd.DataFrame,
    fmt: str,
    columns: dict[str, Column] = SUMMARY_COLUMNS,
    *,
    break_on: str | None = None,
) -> str:
    """The report as text: ``table`` and ``markdown`` for people, ``csv`` and ``json`` (every
    column, full precision, NaN as null) for programs. A ``table`` has a blank line wherever
    the ``break_on`` column's value changes (a campaign's controllers)."""
    if fmt == "json":
        return json.dumps(jsonable(frame.to_dict(orient="records")), indent=2)
    if fmt == "csv":
        # Nested values (link counters, a comparison's seeds) as JSON, not Python reprs.
        flat = frame.apply(
            lambda column: column.map(
                lambda v: json.dumps(v, sort_keys=True) if isinstance(v, dict | list) else v
            )
        )
        return str(flat.to_csv(index=False)).rstrip("\n")
    keys = [key for key in columns if key in frame.columns]
    headings = [columns[key].heading for key in keys]
    rows = [
        [_cell(key, value, columns[key]) for key, value in zip(keys, record, strict=True)]
        for record in frame.loc[:, keys].itertuples(index=False)
    ]
    if fmt == "markdown":
        lines = ["| " + " | ".join(headings) + " |", "|" + "|".join("---" for _ in headings) + "|"]
        return "\n".join(lines + ["| " + " | ".join(cells) + " |" for cells in rows])
    if fmt == "table":
        widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(headings)]

        def line(cells: list[str]) -> str:
            aligned = (
                cell.rjust(width) if columns[key].numeric else cell.ljust(width)
                for cell, width, key in zip(cells, widths, keys, strict=True)
            )
            return "  ".join(aligned).rstrip()

        lines = [line(headings), line(["-" * w for w in widths])]
        groups = frame[break_on].tolist() if break_on in frame.columns else [None] * len(rows)
        for index, cells in enumerate(rows):
            if index and groups[index] != groups[index - 1]:
                lines.append("")
            lines.append(line(cells))
        return "\n".join(lines)
    raise ValueError(f"unknown report format {fmt!r}")


# --- daq report --compare ---------------------------------------------------------------

STEP_NOTES = (
    f"rise: 10-90 % of the step; overshoot: % of the step; settling: into ±{SETTLING_BAND:.0%} "
    f"of the step, from the step on; steady-state error: signed mean shortfall over the "
    f"hold's last {STEADY_WINDOW_S:g} s; step error: the paper's signed mean over its window "
    "(positive: short of the target); '-': not reached in every repetition"
)

COMPARE_TABLE: dict[str, tuple[str, str]] = {
    "score_deg": ("score °", "{:.2f}"),
    "yaw_mae_deg": ("yaw |r−y| °", "{:.2f}"),
    "pitch_mae_deg": ("pitch |r−y| °", "{:.2f}"),
    "saturation_share": ("saturated %", "{:.1f}"),
}
"""The ranking's columns: heading and number format (``_mean ± _std`` where both exist)."""

REJECTION_TABLE: dict[str, tuple[str, str]] = {
    "peak_deg": ("peak |y−r| °", "{:.2f}"),
    "recovery_s": ("recovery s", "{:.2f}"),
    "recovered_share": ("recovered %", "{:.0f}"),
    "residual_deg": ("residual °", "{:.2f}"),
    "lab_mean_deg": ("lab mean (y−r) °", "{:+.2f}"),
}
"""Disturbance rejection's columns, one row per axis (:mod:`daq.rejection`)."""

STEP_TABLE: dict[str, tuple[str, str]] = {
    "step_error_deg": ("step error °", "{:+.2f}"),
    "rise_time_s": ("rise s", "{:.2f}"),
    "overshoot_pct": ("overshoot %", "{:.1f}"),
    "settling_time_s": ("settling s", "{:.2f}"),
    "steady_state_error_deg": ("steady-state error °", "{:+.2f}"),
}
"""The step response's columns, one row per axis."""


def _statistic(row: Mapping[Any, Any], key: str, pattern: str) -> str:
    """``mean ± std`` of a metric, in ``pattern``; the mean alone for a single repetition."""
    if key == "score_deg":
        return _number(row[key], pattern)
    mean, std = row[f"{key}_mean"], row[f"{key}_std"]
    scale = 100.0 if key == "saturation_share" or key.endswith("_share") else 1.0
    text = _number(mean * scale, pattern)
    if text != "-" and std is not None and math.isfinite(std):
        text += " ± " + _number(std * scale, pattern.replace("+", ""))
    return text


def _number(value: Any, pattern: str) -> str:
    if value is None or not math.isfinite(float(value)):
        return "-"
    return pattern.format(float(value))


def _references(comparison: Comparison) -> list[pd.DataFrame]:
    table = comparison.table
    return [group for _, group in table.groupby("reference_key", sort=False)]


def comparison_tables(comparison: Comparison) -> list[Table]:
    """The ranking as rich tables: per reference, the groups in rank order and, for a
    step, a second table of the step response per axis."""
    from rich import box
    from rich.table import Table

    tables = []
    for groups in _references(comparison):
        reference = str(groups["reference"].iloc[0])
        is_step = groups["reference_settings"].iloc[0].get("kind") == "step"
        ranking = Table(
            title=f"[bold]{reference}[/bold]: ranking", box=box.SIMPLE_HEAD, title_justify="left"
        )
        for heading in ("#", "controller", "gains", "n"):
            ranking.add_column(heading, justify="right" if heading in ("#", "n") else "left")
        for heading, _ in COMPARE_TABLE.values():
            ranking.add_column(heading, justify="right")
        for record in groups.to_dict(orient="records"):
            ranking.add_row(
                str(record["rank"]),
                str(record["controller"]),
                str(record["gains"]),
                str(record["repetitions"]),
                *(_statistic(record, key, pattern) for key, (_, pattern) in COMPARE_TABLE.items()),
            )
        tables.append(ranking)
        if groups["rejection_deg_mean"].notna().any():
            tables.append(_axis_table(groups, reference, "disturbance rejection", REJECTION_TABLE))
        if not is_step:
            continue
        tables.append(_axis_table(groups, reference, "step response", STEP_TABLE))
    return tables


def _axis_table(
    groups: pd.DataFrame, reference: str, what: str, columns: dict[str, tuple[str, str]]
) -> Table:
    """Per group, in rank order, one row per axis of ``columns``' statistics."""
    from rich import box
    from rich.table import Table

    table = Table(
        title=f"[bold]{reference}[/bold]: {what}, in the ranking's order",
        box=box.SIMPLE_HEAD,
        title_justify="left",
    )
    for heading in ("#", "controller", "gains", "axis"):
        table.add_column(heading, justify="right" if heading == "#" else "left")
    for heading, _ in columns.values():
        table.add_column(heading, justify="right")
    for record in groups.to_dict(orient="records"):
        for axis in ("yaw", "pitch"):
            first = axis == "yaw"
            table.add_row(
                str(record["rank"]) if first else "",
                str(record["controller"]) if first else "",
                str(record["gains"]) if first else "",
                axis,
                *(_statistic(record, f"{axis}_{key}", p) for key, (_, p) in columns.items()),
                end_section=not first,
            )
    return table


def comparison_notes(comparison: Comparison) -> tuple[str, str]:
    """What the tables need said once: before them, how they are ranked and what the spread
    is; after them, how the step response is measured (empty without a step)."""
    before = (
        f"Ranked per reference by the score: {RANKED_BY}. Cells: mean ± {SPREAD}; n: repetitions."
    )
    if comparison.table["rejection_deg_mean"].notna().any():
        before += f" Ranked {REJECTION_RANKED_BY}."
    kinds = {settings.get("kind") for settings in comparison.table["reference_settings"]}
    return before, (STEP_NOTES[0].upper() + STEP_NOTES[1:] + ".") if "step" in kinds else ""


def comparison_frame(comparison: Comparison) -> pd.DataFrame:
    """The ranking for programs: one row per group, every statistic at full precision."""
    return comparison.table.drop(columns=["reference_key", "group"])


def render_comparison(comparison: Comparison, fmt: str) -> str:
    """The ranking as ``json`` (groups, with what they are ranked by and the spread's
    meaning), ``csv`` (the groups) or ``markdown``; ``table`` is :func:`comparison_tables`."""
    frame = comparison_frame(comparison)
    if fmt == "json":
        document = {
            "ranked_by": RANKED_BY,
            "rejection_ranked_by": REJECTION_RANKED_BY,
            "spread": SPREAD,
            "step_notes": STEP_NOTES,
            "groups": frame.to_dict(orient="records"),
            "left_out": comparison.left_out,
        }
        return json.dumps(jsonable(document), indent=2)
    if fmt == "csv":
        return render(frame, "csv")
    if fmt == "markdown":
        lines = [comparison_notes(comparison)[0], ""]
        headings = ["reference", "#", "controller", "gains", "n"]
        headings += [heading for heading, _ in COMPARE_TABLE.values()]
        lines += ["| " + " | ".join(headings) + " |", "|" + "|".join("---" for _ in headings) + "|"]
        for record in frame.to_dict(orient="records"):
            cells = [str(record[key]) for key in ("reference", "rank", "controller", "gains")]
            cells.append(str(record["repetitions"]))
            cells += [_statistic(record, key, p) for key, (_, p) in COMPARE_TABLE.items()]
            lines.append("| " + " | ".join(cells) + " |")
        steps = frame[[s.get("kind") == "step" for s in frame["reference_settings"]]]
        if len(steps):
            lines += ["", f"Step response: {STEP_NOTES}.", ""]
            headings = ["reference", "#", "controller", "axis"]
            headings += [heading for heading, _ in STEP_TABLE.values()]
            lines.append("| " + " | ".join(headings) + " |")
            lines.append("|" + "|".join("---" for _ in headings) + "|")
            for record in steps.to_dict(orient="records"):
                for axis in ("yaw", "pitch"):
                    cells = [str(record[key]) for key in ("reference", "rank", "controller")]
                    cells.append(axis)
                    cells += [
                        _statistic(record, f"{axis}_{key}", p) for key, (_, p) in STEP_TABLE.items()
                    ]
                    lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)
    raise ValueError(f"unknown report format {fmt!r}")


# --- daq report --metric disturbance ----------------------------------------------------

DISTURBANCE_COLUMNS: dict[str, Column] = {
    "recording": Column("recording"),
    "controller": Column("controller"),
    "hold": Column("hold", "{}", True),
    "setpoint_deg": Column("setpoint °", "{:g}", True),
    "axis": Column("axis"),
    "event": Column("event", "{:.0f}", True),
    "source": Column("source"),
    "event_s": Column("at s", "{:.2f}", True),
    "peak_deg": Column("peak °", "{:+.2f}", True),
    "recovery_s": Column("recovery s", "{:.2f}", True),
    "residual_deg": Column("residual °", "{:.2f}", True),
    "lab_mean_deg": Column("lab mean °", "{:+.2f}", True),
    "left_out_s": Column("left out s", "{:.1f}", True),
}


def disturbance_report(
    paths: Iterable[Path], settings: Any = None
) -> tuple[pd.DataFrame, list[Unreadable], list[str]]:
    """Per recording, hold, event and axis, its rejection (:func:`daq.rejection.disturbance_rows`);
    the unreadable recordings; and a line per recording with stretches left out, saying how
    much."""
    import pandas as pd

    from daq.analysis.rejection import Settings, disturbance_rows, left_out_spans

    settings = settings or Settings()
    given = list(paths)
    rows: list[dict[str, Any]] = []
    unreadable, notes = [], []
    for path in find_recordings(given):
        try:
            frame = load(path)
            found = disturbance_rows(frame, settings)
        except DaqError as exc:
            problem = exc.problem if isinstance(exc, RecordingError) else str(exc)
            unreadable.append(Unreadable(path, problem))
            continue
        shown = _shown_as(path, given)
        controller = frame.attrs.get("trial", {}).get("spec", {}).get("controller", "")
        rows += [{"recording": shown, "controller": controller} | row for row in found]
        spans = left_out_spans(frame)
        if spans:
            total = float(frame.attrs["trial"]["import"].get("left_out_s", math.nan))
            length = float(frame["time_s"].iloc[-1]) if len(frame) else math.nan
            kinds = ", ".join(
                f"{sum(s.kind == kind for s in spans)} {kind}(s)" for kind in ("gap", "freeze")
            )
            notes.append(
                f"{shown}: {kinds} left out of every metric: {total:.1f} of {length:.1f} s "
                f"({100 * total / length:.0f} %)"
            )
    return pd.DataFrame(rows), unreadable, notes
