"""``daq report`` and ``daq plot`` on folders made as a person makes them: ``daq schedule``
with worker processes and ``daq sweep`` on a local Dask cluster, every command a subprocess.
(The in-process tests of the same are in ``tests/unit/test_report_campaign.py``.)"""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.support import PYTHON, REPO, png_size

SCHEDULE = """
[defaults]
reference = "figure8"
period_s = 2
duration_s = 2

[[trial]]
label = "hanus"
controller = "svd-hanus"
repeat = 2
seed = 3

[[trial]]
label = "open"
controller = "open-loop"

[[trial]]
label = "hanus-kp1"
controller = "svd-hanus"
kp = 1.0
"""

SWEEP = """
[trial]
controller = "svd-hanus"
reference = "figure8"
period_s = 2
duration_s = 2
[grid]
kp = [0.5, 2.0]
[random]
samples = 2
seed = { integers = [0, 1000] }
"""


def daq(cwd: Path, *args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PYTHON, "-m", "daq", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,  # seconds on an idle machine; generous for a loaded one
        env=os.environ | {"PYTHONPATH": str(REPO)},
        check=False,
    )


def json_rows(cwd: Path, folder: Path) -> list[dict[str, Any]]:
    done = daq(cwd, "report", folder, "-f", "json")
    assert done.returncode == 0, done.stderr
    rows: list[dict[str, Any]] = json.loads(done.stdout)
    return rows


def test_a_campaign_run_in_worker_processes_reports_and_plots_in_its_run_order(
    tmp_path: Path,
) -> None:
    (tmp_path / "small.toml").write_text(SCHEDULE)
    ran = daq(tmp_path, "schedule", "small.toml", "--out", "runs", "--jobs", "2")
    assert ran.returncode == 0, ran.stderr[-2000:]
    rows = json_rows(tmp_path, Path("runs"))
    assert [(r["run"], r["label"], r["seed"], r["controller"]) for r in rows] == [
        (1, "hanus-r1", 3, "svd-hanus"),
        (2, "hanus-r2", 4, "svd-hanus"),
        (4, "hanus-kp1", 0, "svd-hanus"),
        (3, "open", 0, "open-loop"),
    ]
    assert all(r["exit_status"] == "success" for r in rows)
    table = daq(tmp_path, "report", "runs")
    assert table.returncode == 0, table.stderr
    assert table.stdout.splitlines()[2:].count("") == 1  # between the two controllers
    plotted = daq(tmp_path, "plot", "runs", "-o", "grid.png")
    assert plotted.returncode == 0, plotted.stderr
    assert "grid of 4 trials" in plotted.stdout
    width, height = png_size(tmp_path / "grid.png")
    assert height > 0.4 * width  # two rows: svd-hanus's three trials, then open-loop's


@pytest.mark.slow  # a local Dask cluster starts and preloads its worker: some 15 s
def test_a_sweep_run_on_dask_reports_its_table_and_plots(tmp_path: Path) -> None:
    (tmp_path / "small.toml").write_text(SWEEP)
    ran = daq(tmp_path, "sweep", "small.toml", "--out", "s", "--workers", "1", "--quiet")
    assert ran.returncode == 0, ran.stderr[-2000:]
    rows = json_rows(tmp_path, Path("s"))
    assert [r["label"] for r in rows] == ["kp=0.5-r1", "kp=2-r1", "kp=0.5-r2", "kp=2-r2"]
    assert [r["point"] for r in rows] == [0, 1, 2, 3]
    assert rows[0]["seed"] == rows[1]["seed"] != rows[2]["seed"] == rows[3]["seed"]
    assert all(r["outcome"] == "success" and r["beta"] > 0 for r in rows)
    as_csv = daq(tmp_path, "report", "s", "-f", "csv")
    assert as_csv.returncode == 0, as_csv.stderr
    parsed = list(csv.DictReader(io.StringIO(as_csv.stdout)))
    assert [float(r["yaw_error_deg"]) for r in parsed] == [r["yaw_error_deg"] for r in rows]
    plotted = daq(tmp_path, "plot", "s", "-o", "kp.png")
    assert plotted.returncode == 0, plotted.stderr
    assert "lines of 4 trials over kp" in plotted.stdout
    png_size(tmp_path / "kp.png")
