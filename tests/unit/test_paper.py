"""The paper's numbers recomputed from its raw logs (skipped where the logs are absent)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from daq.analysis.paper import PAPER_STEPS, PAPER_TABLE1, comparison, paper_value
from daq.analysis.report import report_frame
from daq.trial.importer import import_log, paper_requests

# FACTS.md: the values recomputed from the lab's logs with the paper's rules.
FACTS_TABLE1 = {
    (0.5, 120.0): (8.44, 4.84),
    (0.5, 60.0): (9.37, 5.52),
    (2.0, 120.0): (5.19, 2.93),
    (2.0, 60.0): (6.43, 3.84),
    (2.0, 30.0): (7.35, 4.69),
    (2.0, 15.0): (12.02, 6.68),
}
FACTS_STEPS = {2.0: (2.20, 1.94), 0.5: (4.65, 3.74)}


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.support import paper_data_dir

    paper = paper_data_dir()
    if not (paper / "trajectories").is_dir():
        pytest.skip(f"the paper's raw logs are not at {paper} (set DAQ_PAPER_DATA)")
    folder = tmp_path_factory.mktemp("paper")
    for request in paper_requests(paper):
        import_log(request, folder / f"{request.log.stem}.mcap")
    return folder


def test_all_eight_logs_reproduce_the_recomputed_values(imported: Path) -> None:
    report = report_frame([imported])
    assert len(report) == 8
    trajectories = report[report["metric"] == "trajectory"]
    steps = report[report["metric"] == "step"]
    assert len(trajectories) == 6 and len(steps) == 2
    for row in trajectories.to_dict(orient="records"):
        yaw, pitch = FACTS_TABLE1[(row["kp"], row["period_s"])]
        assert row["yaw_error_deg"] == pytest.approx(yaw, abs=0.01), row["recording"]
        assert row["pitch_error_deg"] == pytest.approx(pitch, abs=0.01), row["recording"]
    for row in steps.to_dict(orient="records"):
        yaw, pitch = FACTS_STEPS[row["kp"]]
        assert row["yaw_error_deg"] == pytest.approx(yaw, abs=0.01), row["recording"]
        assert row["pitch_error_deg"] == pytest.approx(pitch, abs=0.01), row["recording"]


def test_the_comparison_is_grouped_like_table_1(imported: Path) -> None:
    table = comparison(report_frame([imported]))
    assert list(table["table"]) == ["Table 1"] * 6 + ["steps"] * 2
    assert list(zip(table["kp"][:6], table["duration_s"][:6], strict=True)) == [
        (v.kp, v.duration_s) for v in PAPER_TABLE1
    ]
    # Ours and the paper's agree to the printed precision: only its two roundings show.
    assert table["yaw_diff_deg"].abs().max() <= 0.0151
    assert table["pitch_diff_deg"].abs().max() <= 0.0051


def test_report_paper_prints_ours_theirs_and_the_difference(cli, imported: Path) -> None:
    result = cli("report", imported, "--paper")
    assert result.code == 0, result.err
    lines = result.out.splitlines()
    assert "yaw paper" in lines[0] and "yaw diff" in lines[0] and "controller" in lines[0]
    assert all("svd-hanus" in line for line in lines[2:])
    assert sum(line.startswith("Table 1") for line in lines) == 6
    assert sum(line.startswith("steps") for line in lines) == 2
    assert any("5.19" in line and "5.18" in line and "+0.01" in line for line in lines)


def run(**changes: object) -> dict[str, object]:
    row: dict[str, object] = {
        "metric": "trajectory",
        "controller": "svd-hanus",
        "kp": 2.0,
        "ki": 1.5,
        "pi_form": "standard",
        "reference": "paper",
        "period_s": 30.0,
        "duration_s": 31.0,
        "amplitude_deg": 90.0,
        "yaw_error_deg": 2.0,
        "pitch_error_deg": 2.0,
    }
    return row | changes


def test_paper_values_are_looked_up_for_runs_like_the_papers() -> None:
    assert paper_value(run()) == PAPER_TABLE1[4]
    assert paper_value(run(metric="step", amplitude_deg=30.0, period_s=None)) == PAPER_STEPS[0]
    assert paper_value(run(metric="step", amplitude_deg=-30.0, kp=0.5)) == PAPER_STEPS[1]
    # Nothing like the paper's runs: no number to compare with.
    assert paper_value(run(period_s=45.0)) is None
    assert paper_value(run(ki=1.0)) is None
    for other in ("diag-pi", "svd-pi", "open-loop"):  # gains alike, but not the paper's law
        assert paper_value(run(controller=other)) is None
    assert paper_value(run(pi_form="parallel")) is None
    assert paper_value(run(reference="figure8", period_s=30.0)) is None
    assert paper_value(run(duration_s=5.0)) is None  # stopped before the trajectory's end
    assert paper_value(run(metric="step", amplitude_deg=5.0)) is None
    step = {"metric": "step", "amplitude_deg": -30.0}
    # No hold window in the trial (no step error), or a limb that went the opposite way.
    assert paper_value(run(**step, yaw_error_deg=math.nan)) is None
    assert paper_value(run(**step, pitch_error_deg=None)) is None
    assert paper_value(run(**step, yaw_error_deg=31.0)) is None
