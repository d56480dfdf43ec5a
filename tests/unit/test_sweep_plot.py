"""``daq plot`` on a sweep folder: the heat map with the β = 1 contour, and error against
one axis with the spread across draws and where β crosses 1. The sweeps are tiny and run
in this process (no cluster)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.image import AxesImage
from matplotlib.lines import Line2D

from daq.analysis.campaign_plot import beta_crossing, sweep_axes, sweep_figure
from daq.campaign.sweep import InlineExecutor, load_sweep, parse_plan, run_sweep
from daq.core.errors import ConfigError
from tests.support import TINY_SWEEP, CliResult, run_tiny_sweep

PLAN = TINY_SWEEP


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_tiny_sweep(tmp_path_factory.mktemp("sweep") / "s")


def test_beta_crossing_interpolates_between_grid_points() -> None:
    assert beta_crossing([1.0, 2.0, 4.0], [0.5, 0.8, 1.4]) == pytest.approx(2.0 + 2.0 / 3.0)
    assert beta_crossing([1.0, 2.0], [0.5, 0.9]) is None
    assert beta_crossing([1.0, 2.0, 3.0], [1.2, float("nan"), 0.8]) == pytest.approx(2.0)


def test_two_axes_give_a_heat_map_per_error_axis_with_the_beta_contour(sweep_dir: Path) -> None:
    frame = load_sweep(sweep_dir)
    assert sweep_axes(frame) == ["kp", "ki"]
    figure = sweep_figure(frame)
    maps = [ax for ax in figure.axes if ax.get_images()]
    assert [ax.get_title() for ax in maps] == ["yaw error", "pitch error"]
    image: AxesImage = maps[0].get_images()[0]
    data = np.asarray(image.get_array())
    assert data.shape == (2, 3)  # K_I rows, K_P columns
    # Each cell is the median over the draws of that point's trials.
    expected = frame.groupby(["ki", "kp"])["yaw_error_deg"].median().unstack("kp").to_numpy()
    np.testing.assert_allclose(data, expected)
    # β (paper's w(s)) crosses 1 at K_P = 2, between the grid's 1.0 and 4.0.
    assert frame.loc[frame["kp"] == 1.0, "beta"].lt(1).all()
    assert frame.loc[frame["kp"] == 4.0, "beta"].gt(1).all()
    labels = [line.get_label() for line in maps[0].get_lines()]
    assert "β = 1 (robust-stability bound)" in labels
    contours = [c for c in maps[0].collections if c.get_gid() == "beta-contour"]
    assert contours


def test_one_axis_gives_lines_with_the_spread_and_the_beta_bound(sweep_dir: Path) -> None:
    frame = load_sweep(sweep_dir)
    figure = sweep_figure(frame, axes=["kp"])
    panels = [ax for ax in figure.axes if ax.get_lines()]
    assert len(panels) == 4  # (yaw, pitch) for each K_I
    ax = panels[0]
    assert ax.get_title() == "yaw error · $K_I$ = 0.5"
    median = next(line for line in ax.get_lines() if line.get_label() == "median")
    subset = frame[frame["ki"] == 0.5]
    np.testing.assert_allclose(
        np.asarray(median.get_ydata(), dtype=float),
        subset.groupby("kp")["yaw_error_deg"].median().to_numpy(),
    )
    band = next(c for c in ax.collections if isinstance(c, PolyCollection))
    assert band.get_label() == "min–max of 2 draws"
    bound = [line for line in ax.get_lines() if line.get_gid() == "beta-bound"]
    assert len(bound) == 1 and isinstance(bound[0], Line2D)
    crossing = float(np.asarray(bound[0].get_xdata())[0])
    assert 1.0 < crossing < 4.0


def test_cli_plots_a_sweep_folder(
    sweep_dir: Path, tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    png = tmp_path / "map.png"
    result = cli("plot", sweep_dir, "--out", png)
    assert result.code == 0, result.err
    assert "heat map of 12 trials over kp, ki" in result.out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = tmp_path / "kp.svg"
    result = cli("plot", sweep_dir, "--out", lines, "--axes", "kp")
    assert result.code == 0 and "lines of 12 trials over kp" in result.out
    assert 'id="beta-bound' in lines.read_text()


@pytest.mark.parametrize(
    ("axes", "problem"),
    [
        ("kd", "--axes kd: not a swept axis of this sweep; choose from: kp, ki, seed"),
        ("kp,ki,seed", "--axes takes one or two swept axes, got 3"),
    ],
)
def test_cli_axes_errors(
    sweep_dir: Path, tmp_path: Path, cli: Callable[..., CliResult], axes: str, problem: str
) -> None:
    result = cli("plot", sweep_dir, "--out", tmp_path / "x.png", "--axes", axes)
    assert result.code == 1 and result.err == f"error: {problem}\n"
    assert not (tmp_path / "x.png").exists()


def test_axes_are_only_for_sweep_folders(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    (tmp_path / "r").mkdir()
    result = cli("plot", tmp_path / "r", "--out", tmp_path / "x.png", "--axes", "kp")
    assert result.code == 1 and "--axes is for a sweep folder" in result.err


def test_failed_points_are_left_out_and_counted(tmp_path: Path) -> None:
    # A 1 degree angle limit aborts those trials as soon as the limb bends.
    text = (
        PLAN.split("[grid]")[0]
        + '[grid]\nkp = [0.5, 2.0]\n"safety.angle_limit_deg" = [1.0, 150.0]\n'
    )
    run_sweep(parse_plan(text, "tight", "tight.toml"), tmp_path / "s", InlineExecutor())
    frame = load_sweep(tmp_path / "s")
    assert (frame["outcome"] != "success").sum() == 2
    figure = sweep_figure(frame, axes=["kp"])
    assert "4 trials, 2 did not complete (left out)" in figure.get_suptitle()
    medians = [
        line for ax in figure.axes for line in ax.get_lines() if line.get_label() == "median"
    ]
    assert np.isnan(np.asarray(medians[0].get_ydata(), dtype=float)).all()  # limit 1°
    assert np.isfinite(np.asarray(medians[2].get_ydata(), dtype=float)).all()  # limit 150°


def test_a_sweep_with_no_numeric_axis_is_one_error(tmp_path: Path) -> None:
    text = PLAN.split("[grid]")[0] + '[grid]\npi_form = ["standard", "parallel"]\n'
    run_sweep(parse_plan(text, "forms", "forms.toml"), tmp_path / "s", InlineExecutor())
    with pytest.raises(ConfigError, match="no numeric grid axis"):
        sweep_figure(load_sweep(tmp_path / "s"))
