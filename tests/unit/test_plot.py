"""``daq plot``: real PNG, SVG and PDF files from short simulated recordings.

The recordings (the ``recordings`` fixture in ``tests/conftest.py``) are made once per module
with ``daq run`` in-process on the virtual clock (a few seconds of trial each); each test
then plots them.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

import daq
from daq.analysis.campaign_plot import campaign_figure, grid_columns
from daq.analysis.metrics import summary
from daq.analysis.plot import END_MARKER, PNG_DPI, YAW_COLOUR, missing_panels, recording_figure
from tests.support import PNG_SIGNATURE, CliResult, png_size

RECORDING_LABELS = [
    "yaw (°)",
    "pitch (°)",
    "error r − y (°)",
    "PWM duty (fraction)",
    "lateness (ms)",
]


def one_error_line(result: CliResult, *fragments: str) -> str:
    assert result.code == 1, (result.code, result.out, result.err)
    lines = [line for line in result.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.err
    assert "Traceback" not in result.err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def panels(figure: Figure) -> list[Any]:
    # Any, not Axes: matplotlib types a line's get_xdata/get_ydata as ArrayLike and its
    # get_label as object, too loose for the indexing and comparing the tests do with them.
    return [ax for ax in figure.axes if ax.get_visible()]


def end_markers(ax: Axes) -> list[Line2D]:
    return [line for line in ax.get_lines() if (line.get_gid() or "").startswith(END_MARKER)]


# --- one recording -------------------------------------------------------------------------


def test_a_recording_plots_to_a_png_of_the_figure_size(cli, recordings, tmp_path: Path) -> None:
    out = tmp_path / "trial.png"
    result = cli("plot", recordings["figure8"], "--out", out)
    assert result.code == 0, result.err
    assert f"wrote {out}" in result.out
    figure = recording_figure(daq.load(recordings["figure8"]))
    width, height = png_size(out)
    assert abs(width - figure.get_figwidth() * PNG_DPI) <= 1
    assert abs(height - figure.get_figheight() * PNG_DPI) <= 1
    assert height > width  # five panels stacked
    # Not a blank canvas: the measured yaw line's colour is drawn.
    import matplotlib.image

    pixels = matplotlib.image.imread(out)[..., :3]
    target = np.array([int(YAW_COLOUR[i : i + 2], 16) / 255 for i in (1, 3, 5)])
    assert (np.abs(pixels - target).max(axis=-1) < 0.02).sum() > 500
    assert list(tmp_path.iterdir()) == [out]  # no temporary file left beside it


def test_svg_and_pdf_are_valid_files_of_their_type(cli, recordings, tmp_path: Path) -> None:
    svg, pdf = tmp_path / "trial.svg", tmp_path / "trial.pdf"
    assert cli("plot", recordings["figure8"], "-o", svg).code == 0
    assert cli("plot", recordings["figure8"], "-o", pdf).code == 0
    root = ET.parse(svg).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    text = svg.read_text(encoding="utf-8")
    for label in [*RECORDING_LABELS, "time (s)"]:  # text stays text, so labels are searchable
        assert label in text, label
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
    assert len(data) > 10_000


def test_the_same_recording_gives_the_same_svg(cli, recordings, tmp_path: Path) -> None:
    first, second = tmp_path / "1.svg", tmp_path / "2.svg"
    assert cli("plot", recordings["step"], "-o", first).code == 0
    assert cli("plot", recordings["step"], "-o", second).code == 0
    assert first.read_bytes() == second.read_bytes()


def test_a_recording_has_every_panel_labelled_with_units(recordings) -> None:
    frame = daq.load(recordings["figure8"])
    figure = recording_figure(frame)
    axes = panels(figure)
    assert [ax.get_ylabel() for ax in axes] == RECORDING_LABELS
    assert axes[-1].get_xlabel() == "time (s)"
    yaw = {line.get_label(): line for line in axes[0].get_lines()}
    np.testing.assert_array_equal(yaw["measured"].get_ydata(), frame["yaw_deg"])
    np.testing.assert_array_equal(yaw["reference"].get_ydata(), frame["reference_yaw_deg"])
    error = axes[2].get_lines()[0]
    np.testing.assert_allclose(error.get_ydata(), frame["reference_yaw_deg"] - frame["yaw_deg"])
    assert not any(end_markers(ax) for ax in axes)
    title = figure.get_suptitle()
    row = summary(frame)
    assert "svd-hanus" in title and "figure8" in title and "success" in title
    assert f"yaw {row['yaw_error_deg']:.2f}°" in title
    assert "ended early" not in title


def test_the_command_panel_shows_both_duties_the_limit_and_saturation(recordings) -> None:
    frame = daq.load(recordings["figure8"])
    command = panels(recording_figure(frame))[3]
    lines = {line.get_label(): line for line in command.get_lines()}
    np.testing.assert_array_equal(lines["u₁"].get_ydata(), frame["u1"])
    np.testing.assert_array_equal(lines["u₂"].get_ydata(), frame["u2"])
    limits = sorted(
        float(line.get_ydata()[0]) for line in command.get_lines() if line.get_linestyle() == ":"
    )
    assert limits == [-1.0, 1.0]
    share = summary(frame)["saturation_share"]
    assert 0 < share < 1  # this trial saturates for part of the time: the shading means it
    shaded = [c for c in command.collections if isinstance(c, PolyCollection)]
    assert [c.get_label() for c in shaded] == [f"saturated ({100 * share:.1f} % of ticks)"]
    # ...and it covers the saturated ticks, no others: each run of them, one tick per edge.
    runs = shaded[0].get_paths()
    covered = sum(float(np.ptp(np.asarray(run.vertices)[:, 0])) for run in runs)
    saturated = frame["saturated"].to_numpy()
    assert len(runs) == int(saturated[0]) + int((np.diff(saturated.astype(int)) == 1).sum())
    assert covered == pytest.approx(saturated.sum() * 0.01, abs=0.01 * len(runs))


def test_a_lower_duty_limit_is_the_one_drawn(cli, tmp_path: Path) -> None:
    path = tmp_path / "limited.mcap"
    assert cli("run", "-d", "2", "--max-duty", "0.4", "-q", "--out", path).code == 0
    command = panels(recording_figure(daq.load(path)))[3]
    limits = {round(float(line.get_ydata()[0]), 6) for line in command.get_lines()[2:]}
    assert limits == {-0.4, 0.4}
    assert command.get_ylim() == pytest.approx((-0.46, 0.46))


def test_a_trial_that_ended_early_has_its_end_marked(cli, recordings, tmp_path: Path) -> None:
    frame = daq.load(recordings["stalled"])
    outcome = frame.attrs["outcome"]
    assert outcome["exit_status"] == "abort"
    end = float(outcome["end_time_s"])
    assert end < 6.0
    figure = recording_figure(frame)
    for ax in panels(figure):
        markers = end_markers(ax)
        assert len(markers) == 1, ax.get_ylabel()
        assert list(np.asarray(markers[0].get_xdata())) == [end, end]
        assert ax.get_xlim() == (0.0, 6.0)  # the planned length, so the part not run shows
    title = figure.get_suptitle()
    assert "ended early" in title and "abort" in title and "sensor stalled" in title
    assert f"{end:.2f} s" in title
    # ...and in the file: the marker is an SVG element.
    svg = tmp_path / "stalled.svg"
    assert cli("plot", recordings["stalled"], "-o", svg).code == 0
    ids = {element.get("id") for element in ET.parse(svg).getroot().iter()}
    assert {f"{END_MARKER}-yaw", f"{END_MARKER}-lateness", "not-run-yaw"} <= ids


def test_a_recording_cut_short_is_marked_as_such(recordings) -> None:
    frame = daq.load(recordings["cut"])
    assert frame.attrs["outcome"] is None and 0 < len(frame) < 400
    figure = recording_figure(frame)
    last = float(frame["time_s"].iloc[-1])
    for ax in panels(figure):
        assert [list(np.asarray(m.get_xdata())) for m in end_markers(ax)] == [[last, last]]
    assert "cut short" in figure.get_suptitle()


def test_an_imported_log_plots_without_the_panels_it_lacks(cli, recordings, tmp_path) -> None:
    frame = daq.load(recordings["imported"])
    figure = recording_figure(frame)
    assert [ax.get_ylabel() for ax in panels(figure)] == RECORDING_LABELS[:3]
    note = missing_panels(frame)
    assert "imported lab log" in note and "PWM commands" in note and "tick lateness" in note
    assert note in "\n".join(text.get_text() for text in figure.texts)  # said on the figure
    assert "imported" in figure.get_suptitle()
    out = tmp_path / "imported.png"
    result = cli("plot", recordings["imported"], "-o", out)
    assert result.code == 0, result.err
    assert f"note: {note}" in result.out
    png_size(out)
    assert missing_panels(daq.load(recordings["figure8"])) == ""


# --- campaigns -----------------------------------------------------------------------------


def test_a_campaign_folder_plots_as_a_grid_of_its_trials(cli, recordings, tmp_path) -> None:
    folder = recordings["figure8"].parent
    out = tmp_path / "campaign.png"
    result = cli("plot", folder, "--out", out)
    assert result.code == 0, result.err
    assert "grid of 3 trials" in result.out
    width, height = png_size(out)
    assert width > height  # three panels side by side

    frames = [daq.load(path) for path in sorted(folder.glob("*.mcap"))]
    figure = campaign_figure(frames)
    axes = panels(figure)
    assert len(axes) == 3
    for ax, frame in zip(axes, frames, strict=True):
        row = summary(frame)
        title = ax.get_title()
        assert row["controller"] in title and row["reference"] in title
        assert f"$K_P$ = {row['kp']:g}" in title and f"$K_I$ = {row['ki']:g}" in title
        for axis in ("yaw", "pitch"):
            value = row[f"{axis}_error_deg"]
            assert (f"{axis} {value:.2f}°" if math.isfinite(value) else f"{axis} n/a") in title
        drawn = [line.get_ydata() for line in ax.get_lines() if not line.get_gid()]
        assert len(drawn) == 4  # reference and measurement, both axes
        np.testing.assert_array_equal(drawn[1], frame["yaw_deg"])
        np.testing.assert_array_equal(drawn[3], frame["pitch_deg"])
        assert ax.get_xlabel() == "time (s)"
    assert axes[0].get_ylabel() == "bend angle (°)"
    assert "step error" in axes[1].get_title() and "mean |r − y|" in axes[0].get_title()
    stalled = axes[2]
    assert "abort at" in stalled.get_title() and len(end_markers(stalled)) == 1
    assert not end_markers(axes[0]) and not end_markers(axes[1])


def test_several_recordings_and_an_imported_log_share_a_grid(cli, recordings, tmp_path) -> None:
    out = tmp_path / "grid.pdf"
    paths = [recordings[name] for name in ("figure8", "step", "cut", "imported")]
    result = cli("plot", *paths, "-o", out, "--title", "four trials")
    assert result.code == 0, result.err
    assert "grid of 4 trials" in result.out
    assert out.read_bytes().startswith(b"%PDF-")
    figure = campaign_figure([daq.load(p) for p in paths], title="four trials")
    assert figure.get_suptitle() == "four trials"
    assert len(panels(figure)) == 4 and len(figure.axes) == 4  # a 2 x 2 grid, nothing empty
    assert "cut short" in panels(figure)[2].get_title()
    assert "(imported)" in panels(figure)[3].get_title()
    assert "(imported)" not in panels(figure)[0].get_title()


@pytest.mark.parametrize(
    ("count", "columns"), [(1, 1), (2, 2), (3, 3), (4, 2), (5, 3), (6, 3), (8, 4), (9, 3), (20, 4)]
)
def test_grid_columns(count: int, columns: int) -> None:
    assert grid_columns(count) == columns


def test_empty_cells_of_a_grid_are_hidden(recordings) -> None:
    frames = [
        daq.load(recordings[name]) for name in ("figure8", "step", "stalled", "cut", "imported")
    ]
    figure = campaign_figure(frames)
    assert len(figure.axes) == 6 and len(panels(figure)) == 5


# --- bad input -----------------------------------------------------------------------------


def test_a_missing_recording_is_one_clear_error(cli, tmp_path: Path) -> None:
    out = tmp_path / "x.png"
    one_error_line(cli("plot", tmp_path / "nope.mcap", "-o", out), "nope.mcap", "no such")
    assert not out.exists()


def test_a_file_that_is_not_a_recording_is_one_clear_error(cli, tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("time_s,yaw_deg\n")
    out = tmp_path / "x.png"
    one_error_line(cli("plot", text, "-o", out), "notes.mcap", "not an MCAP file")
    assert not out.exists()


def test_a_folder_with_a_corrupt_recording_names_it(cli, recordings, tmp_path: Path) -> None:
    folder = tmp_path / "campaign"
    folder.mkdir()
    (folder / "good.mcap").write_bytes(recordings["figure8"].read_bytes())
    (folder / "bad.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    out = tmp_path / "x.png"
    one_error_line(cli("plot", folder, "-o", out), "bad.mcap")
    assert not out.exists()


def test_an_empty_folder_is_one_clear_error(cli, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    one_error_line(cli("plot", tmp_path / "empty", "-o", tmp_path / "x.png"), "no .mcap")


@pytest.mark.parametrize(("name", "says"), [("plot.jpg", "'.jpg'"), ("plot", "no format")])
def test_an_unknown_output_format_is_one_clear_error(cli, recordings, tmp_path, name, says):
    line = one_error_line(cli("plot", recordings["figure8"], "-o", tmp_path / name), says)
    assert ".png, .svg or .pdf" in line
    assert list(tmp_path.iterdir()) == []


def test_an_unwritable_output_is_one_clear_error(cli, recordings, tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    one_error_line(
        cli("plot", recordings["figure8"], "-o", blocker / "sub" / "x.png"),
        f"--out {blocker / 'sub' / 'x.png'}",
        "is a file, not a folder",
    )
    (tmp_path / "folder.png").mkdir()
    one_error_line(cli("plot", recordings["figure8"], "-o", tmp_path / "folder.png"), "folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "folder.png"]
    assert list((tmp_path / "folder.png").iterdir()) == []


def test_a_failed_write_leaves_no_half_written_file(cli, recordings, tmp_path, monkeypatch):
    out = tmp_path / "trial.png"
    out.write_bytes(b"the previous plot")

    def disk_full(self, stream, **kwargs):
        stream.write(PNG_SIGNATURE + b"half a picture")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", disk_full)
    one_error_line(cli("plot", recordings["figure8"], "-o", out), "No space left on device")
    assert out.read_bytes() == b"the previous plot"
    assert [p.name for p in tmp_path.iterdir()] == ["trial.png"]


def test_a_missing_output_folder_is_refused_not_made(cli, recordings, tmp_path: Path) -> None:
    out = tmp_path / "figures" / "2026" / "trial.svg"
    one_error_line(
        cli("plot", recordings["step"], "-o", out), f"the folder {out.parent} does not exist"
    )
    assert list(tmp_path.iterdir()) == []


def test_out_is_required(cli, recordings) -> None:
    result = cli("plot", recordings["figure8"])
    assert result.code == 2 and "--out" in result.err


# --- how it loads ----------------------------------------------------------------------------


def test_a_recording_without_samples_still_plots(cli, recordings, tmp_path: Path) -> None:
    from daq.core.samples import Outcome
    from daq.recording.writer import McapRecorder

    trial = dict(daq.load(recordings["figure8"]).attrs["trial"])
    trial.pop("format_version")
    path = tmp_path / "empty.mcap"
    recorder = McapRecorder(path)
    recorder.start(trial)
    recorder.stop(Outcome("fail", "link failed before the first tick", 0, 0, math.nan, 0.0))
    figure = recording_figure(daq.load(path))
    assert "no samples recorded" in [text.get_text() for text in panels(figure)[0].texts]
    assert "fail" in figure.get_suptitle() and "n/a" in figure.get_suptitle()
    out = tmp_path / "empty.png"
    assert cli("plot", path, "-o", out).code == 0
    png_size(out)


def test_skipped_ticks_are_marked_on_the_lateness_panel(recordings, tmp_path: Path) -> None:
    """A loop whose driver stalls for 2.5 periods at tick 50 skips tick 51 (virtual clock)."""
    import asyncio

    from controllers import make_controller
    from daq.core.clock import VirtualClock
    from daq.core.loop import LoopSettings, TimingLoop
    from daq.core.references import Figure8
    from daq.core.safety import SafetyLimits, SafetyMonitor
    from daq.recording.writer import McapRecorder
    from daq.testing import ScriptedDriver

    clock = VirtualClock()
    driver = ScriptedDriver(
        clock,
        lambda t: (math.sin(37 * t), math.cos(41 * t)),
        read_cost_s=lambda tick: 0.025 if tick == 50 else 0.0,
    )
    path = tmp_path / "late.mcap"
    trial = dict(daq.load(recordings["figure8"]).attrs["trial"])
    trial.pop("format_version")
    loop = TimingLoop(
        driver,
        make_controller("svd-hanus"),
        Figure8(),
        clock,
        LoopSettings(rate_hz=100.0, duration_s=1.0),
        SafetyMonitor(SafetyLimits(stall_s=100.0), 0.01),
        [McapRecorder(path)],
    )
    assert asyncio.run(loop.run(trial)).overruns == 1
    frame = daq.load(path)
    lateness = panels(recording_figure(frame))[4]
    lines = {line.get_label(): line for line in lateness.get_lines()}
    skipped = lines["1 skipped tick (overrun)"]
    np.testing.assert_allclose(skipped.get_xdata(), [0.51])
    drawn = lines[next(label for label in lines if label.startswith("lateness, worst"))]
    np.testing.assert_allclose(drawn.get_ydata(), 1e3 * frame["lateness_s"])
    # Tick 52 ran half a period late; the worst was tick 51, 1.5 periods late, so skipped.
    assert frame["lateness_s"].max() == pytest.approx(0.005)
    assert "worst 15.00 ms" in drawn.get_label()


def test_thermal_budget_cuts_are_shown(cli, tmp_path: Path) -> None:
    path = tmp_path / "hot.mcap"
    budget = ("--thermal-window", "1", "--thermal-max-duty", "0.3")
    assert cli("run", "-d", "3", *budget, "-q", "--out", path).code == 0
    frame = daq.load(path)
    cut = (frame["limit_flags"].to_numpy() & 2).astype(bool)
    assert cut.any()  # the budget did cut: otherwise this test shows nothing
    command = panels(recording_figure(frame))[3]
    shaded = {c.get_label(): c for c in command.collections}
    assert "thermal budget cut" in shaded
    runs = shaded["thermal budget cut"].get_paths()
    covered = sum(float(np.ptp(np.asarray(run.vertices)[:, 0])) for run in runs)
    assert covered == pytest.approx(cut.sum() * 0.01, abs=0.01 * len(runs))


def test_a_one_tick_gap_between_saturated_runs_stays_unshaded() -> None:
    from daq.analysis.plot import _flagged_spans

    t = np.arange(8) * 0.01
    mask = np.array([0, 1, 1, 0, 1, 0, 0, 1], dtype=bool)
    spans = _flagged_spans(t, mask)
    assert [(round(a, 6), round(w, 6)) for a, w in spans] == [
        (0.01, 0.02),  # ticks 1-2, held until tick 3
        (0.04, 0.01),  # tick 4 alone: the gap at tick 3 is open
        (0.07, 0.01),  # the last tick, held one period
    ]
    assert _flagged_spans(t, np.zeros(8, dtype=bool)) == []


def test_the_command_panel_draws_what_the_limb_applied(recordings: dict[str, Path]) -> None:
    frame = daq.load(recordings["step"])
    command = panels(recording_figure(frame))[3]
    labels = [line.get_label() for line in command.get_lines()]
    assert "u₁" in labels and "u₁ applied" not in labels  # the simulated limb: as commanded
    # A limb that halved u1 from tick 300 on, and said so.
    frame["u1_applied"] = np.where(frame.index >= 300, 0.5 * frame["u1"], frame["u1"])
    frame["limit_flags"] = np.where(frame.index >= 300, frame["limit_flags"] | 4, 0)
    command = panels(recording_figure(frame))[3]
    lines = {line.get_label(): line for line in command.get_lines()}
    np.testing.assert_array_equal(lines["u₁ applied"].get_ydata(), frame["u1_applied"])
    np.testing.assert_array_equal(lines["u₁ commanded"].get_ydata(), frame["u1"])
    assert "u₂" in lines  # unchanged, drawn once
    assert "the limb cut" in {c.get_label() for c in command.collections}
