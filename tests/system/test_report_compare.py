"""The built-in ``controllers`` schedule, run as a person would (``daq`` in a subprocess, from
a folder of their own), does what its comment says on the simulated limb, and its ranking
reports and plots."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.support import PYTHON, REPO, png_size

pytestmark = pytest.mark.slow  # The module's campaign takes half a minute: its tests are slow.


def daq(cwd: Path, *args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PYTHON, "-m", "daq", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,  # about 30 s on an idle 2-core machine; generous for a loaded one
        env=os.environ | {"PYTHONPATH": str(REPO)},
        check=False,
    )


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    folder = tmp_path_factory.mktemp("controllers")
    run = daq(folder, "schedule", "controllers", "--out", folder / "runs")
    assert run.returncode == 0, run.stderr[-2000:]
    report = daq(folder, "report", folder / "runs", "--compare", "-f", "json")
    assert report.returncode == 0, report.stderr
    groups: list[dict[str, Any]] = json.loads(report.stdout)["groups"]
    return folder, groups


def by_reference(groups: list[dict[str, Any]], kind: str) -> dict[str, dict[str, Any]]:
    return {g["controller"]: g for g in groups if g["reference_settings"]["kind"] == kind}


def test_every_controller_and_reference_is_repeated_over_three_seeds(campaign) -> None:
    _, groups = campaign
    assert len(groups) == 12
    assert all(g["repetitions"] == 3 and g["seeds"] == [1, 2, 3] for g in groups)


def test_the_saturating_reference_saturates_the_coils(campaign) -> None:
    _, groups = campaign
    for controller, group in by_reference(groups, "paper").items():
        assert group["saturation_share_mean"] > 0.5, controller  # measured 71-96 %
    # ...where anti-windup pays: the same decoupled PI without it tracks far worse.
    paper = by_reference(groups, "paper")
    assert paper["svd-hanus"]["score_deg"] < 0.7 * paper["svd-pi"]["score_deg"]


def test_on_the_coupled_reference_the_decoupler_matters(campaign) -> None:
    _, groups = campaign
    circle = by_reference(groups, "circle")
    # measured 36° against 3.5°: the diagonal PI cannot undo the coupling
    assert circle["diag-pi"]["score_deg"] > 3 * circle["svd-pi"]["score_deg"]
    assert circle["svd-pi"]["saturation_share_mean"] < 0.5  # not the saturating one


def test_the_step_gives_its_response_for_the_closed_loops(campaign) -> None:
    _, groups = campaign
    step = by_reference(groups, "step")
    for controller in ("svd-hanus", "svd-pi"):
        for axis in ("yaw", "pitch"):
            assert 0 < step[controller][f"{axis}_rise_time_s_mean"] < 3, controller
            assert 0 < step[controller][f"{axis}_settling_time_s_mean"] < 10, controller
    assert step["svd-hanus"]["rank"] == 1


def test_the_ranking_and_the_grid_plot(campaign) -> None:
    folder, _ = campaign
    ranking = daq(folder, "plot", folder / "runs", "--compare", "--out", folder / "ranking.png")
    assert ranking.returncode == 0, ranking.stderr
    width, height = png_size(folder / "ranking.png")
    assert width > 1500 and height > 400
    grid = daq(folder, "plot", folder / "runs", "--out", folder / "grid.png")
    assert grid.returncode == 0, grid.stderr
    assert "grid of 36 trials" in grid.stdout
    table = daq(folder, "report", folder / "runs", "--compare")
    assert table.returncode == 0, table.stderr
    assert "paper 90° 15 s: ranking" in table.stdout
