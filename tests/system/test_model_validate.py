"""``daq model validate``'s folds in worker processes give the figures they give inline."""

from __future__ import annotations

from pathlib import Path

from daq.model.calibration import load_data, validate_all
from daq.trial.spec import TrialSpec, run_trial
from tests.support import synthetic_run


def test_validation_in_worker_processes_gives_every_fold_s_figures_inline(
    tmp_path: Path,
) -> None:
    for n in (1, 2, 3):
        synthetic_run(tmp_path, n, seconds=5)
    for reference in ("figure8", "step"):
        spec = TrialSpec(reference=reference, duration_s=3.0)
        assert run_trial(spec, tmp_path / f"{reference}.mcap").ok
    runs, logs = load_data([tmp_path], tmp_path / "work")
    assert len(runs) == 3 and len(logs) == 2
    lines: list[str] = []
    inline = validate_all(runs, logs, max_nfev=1, jobs=1)
    pooled = validate_all(runs, logs, max_nfev=1, jobs=2, progress=lines.append)
    assert pooled.open_loop == inline.open_loop and len(inline.open_loop) == 3
    assert pooled.closed_loop == inline.closed_loop and len(inline.closed_loop) == 2
    assert pooled.closed_loop_thermal == inline.closed_loop_thermal
    assert any("on 2 worker processes" in line for line in lines)
