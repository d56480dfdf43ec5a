"""``daq plot --compare``: the ranking of ``daq report --compare`` as a bar chart."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from matplotlib.container import BarContainer

from daq.analysis.campaign_plot import ranking_figure
from daq.analysis.compare import rank
from daq.analysis.plot import PNG_DPI
from daq.analysis.report import comparison_row, read_reports
from daq.trial.spec import TrialSpec
from tests.support import CliResult, assert_one_clear_line, png_size, write_recording

Cli = Callable[..., CliResult]


def offset(yaw: float, pitch: float) -> Callable[[float, np.ndarray], tuple[float, float]]:
    return lambda t, r: (float(r[0]) - yaw, float(r[1]) - pitch)


@pytest.fixture(scope="module")
def compared(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two references, three controllers on one and two on the other, two seeds each, with
    known constant errors."""
    folder = tmp_path_factory.mktemp("compared")
    errors = {
        ("figure8", "svd-hanus"): [(1.0, 2.0), (3.0, 2.0)],
        ("figure8", "svd-pi"): [(4.0, 4.0), (4.0, 6.0)],
        ("figure8", "open-loop"): [(9.0, 7.0), (9.0, 9.0)],
        ("circle", "diag-pi"): [(2.0, 1.0), (2.0, 3.0)],
        ("circle", "svd-hanus"): [(0.5, 0.5), (1.5, 0.5)],
    }
    for (reference, controller), per_seed in errors.items():
        for seed, (yaw, pitch) in enumerate(per_seed):
            spec = TrialSpec(controller=controller, reference=reference, duration_s=1.0, seed=seed)
            name = f"{reference}-{controller}-{seed}.mcap"
            write_recording(folder / name, spec, offset(yaw, pitch), saturated_share=0.25)
    return folder


def test_the_ranking_plots_to_a_png_of_the_figure_size(cli: Cli, compared, tmp_path) -> None:
    out = tmp_path / "ranking.png"
    result = cli("plot", compared, "--compare", "--out", out)
    assert result.code == 0, result.err
    assert f"wrote {out} (ranking of 5 groups, 10 trials, 2 references)" in result.out
    frame, _ = read_reports([compared], comparison_row)
    figure = ranking_figure(rank(frame))
    width, height = (figure.get_size_inches() * PNG_DPI).round().astype(int)
    assert png_size(out) == (width, height)
    assert width > 1000 and height > 400
    pixels = matplotlib.image.imread(out)
    assert pixels.shape[:2] == (height, width)
    assert pixels.std() > 0.05  # something is drawn, not a blank canvas


def test_svg_and_pdf_are_written_too(cli: Cli, compared, tmp_path: Path) -> None:
    assert cli("plot", compared, "--compare", "-o", tmp_path / "r.svg").code == 0
    assert b"<svg" in (tmp_path / "r.svg").read_bytes()[:500]
    assert cli("plot", compared, "--compare", "-o", tmp_path / "r.pdf").code == 0
    assert (tmp_path / "r.pdf").read_bytes().startswith(b"%PDF")


def test_bars_are_the_group_means_in_rank_order_with_the_spread(cli: Cli, compared) -> None:
    frame, _ = read_reports([compared], comparison_row)
    comparison = rank(frame)
    ranked = json.loads(cli("report", compared, "--compare", "-f", "json").out)["groups"]
    figure = ranking_figure(comparison)
    panels = [ax for ax in figure.axes if ax.get_visible() and ax.get_title()]
    assert [ax.get_title() for ax in panels] == ["circle 45° 20 s", "figure8 45° 20 s"]
    for ax in panels:
        groups = [g for g in ranked if g["reference"] == ax.get_title()]
        ticks = [label.get_text().split("\n")[0] for label in ax.get_xticklabels()]
        assert ticks == [f"{g['rank']}. {g['controller']}" for g in groups]
        assert "(°)" in ax.get_ylabel()
        containers = [c for c in ax.containers if isinstance(c, BarContainer)]
        assert [c.get_label() for c in containers] == ["yaw", "pitch"]
        for container, axis in zip(containers, ("yaw", "pitch"), strict=True):
            heights = [bar.get_height() for bar in container.patches]
            assert heights == pytest.approx([g[f"{axis}_mae_deg_mean"] for g in groups])
            assert container.errorbar is not None
            (bars,) = container.errorbar.lines[2]
            spans = [abs(top[1] - bottom[1]) / 2 for bottom, top in bars.get_segments()]
            assert spans == pytest.approx([g[f"{axis}_mae_deg_std"] for g in groups])
    # The known answer: on the circle svd-hanus (mean 0.75°) beats diag-pi (2°), and its
    # yaw spread is the sample std of 0.5 and 1.5.
    circle = [g for g in ranked if g["reference"] == "circle 45° 20 s"]
    assert [g["controller"] for g in circle] == ["svd-hanus", "diag-pi"]
    assert circle[0]["yaw_mae_deg_std"] == pytest.approx(np.std([0.5, 1.5], ddof=1))


def test_a_folder_without_recordings_is_one_clear_error(cli: Cli, tmp_path: Path) -> None:
    result = cli("plot", tmp_path, "--compare", "-o", tmp_path / "r.png")
    assert_one_clear_line(result, "holds no .mcap recordings")
    assert not (tmp_path / "r.png").exists()


def test_nonsense_among_recordings_is_one_clear_error(cli: Cli, compared, tmp_path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_text("not MCAP")
    result = cli("plot", compared, junk, "--compare", "-o", tmp_path / "r.png")
    assert_one_clear_line(result, "junk.mcap")
    assert not (tmp_path / "r.png").exists()


def test_nothing_completed_is_one_clear_error(cli: Cli, tmp_path: Path) -> None:
    spec = TrialSpec(reference="figure8", duration_s=1.0)
    write_recording(tmp_path / "a.mcap", spec, offset(1, 1), exit_status="abort")
    result = cli("plot", tmp_path, "--compare", "-o", tmp_path / "r.png")
    assert_one_clear_line(result, "nothing to rank", "a.mcap: abort")


def test_axes_is_not_for_compare(cli: Cli, compared, tmp_path: Path) -> None:
    result = cli("plot", compared, "--compare", "--axes", "kp", "-o", tmp_path / "r.png")
    assert_one_clear_line(result, "--axes", "--compare")


def test_a_wrong_suffix_fails_before_anything_is_read(cli: Cli, tmp_path: Path) -> None:
    result = cli("plot", tmp_path / "missing", "--compare", "-o", tmp_path / "r.jpg")
    assert_one_clear_line(result, "unknown format '.jpg'")
