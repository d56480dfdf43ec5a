"""One engine, any executor: a sweep in worker processes gives the rows it gives inline."""

from __future__ import annotations

import subprocess
from pathlib import Path

from daq.campaign.sweep import InlineExecutor, load_sweep, parse_plan, run_sweep
from tests.support import PYTHON

PLAN = """
[trial]
controller = "svd-hanus"
reference = "step"
step_on_s = 0.2
step_off_s = 1.2
duration_s = 1.5
[grid]
kp = [0.5, 2.0]
ki = [0.5, 3.0]
"""

SAME = ["point", "point_id", "yaw_error_deg", "pitch_error_deg", "samples", "outcome", "beta"]


def test_a_sweep_in_worker_processes_gives_the_rows_it_gives_inline(tmp_path: Path) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN)
    pooled = tmp_path / "pooled"
    command = [PYTHON, "-m", "daq", "sweep", str(plan), "--out", str(pooled), "--jobs", "2", "-q"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = process.communicate(timeout=300)
    assert process.returncode == 0, err
    run_sweep(parse_plan(PLAN, "plan", str(plan)), tmp_path / "inline", InlineExecutor())
    rows, inline = load_sweep(pooled), load_sweep(tmp_path / "inline")
    assert len(rows) == 4 and rows[SAME].equals(inline[SAME])
    assert rows.attrs["sweep"]["runs"][0]["executor"] == {"kind": "processes", "workers": 2}
    # Run elsewhere than the command's own process, by at most two workers.
    workers = {str(worker).rsplit(":", 1)[1] for worker in rows["worker"]}
    assert 1 <= len(workers) <= 2 and str(process.pid) not in workers
