"""Controller plug-ins in a fresh ``daq`` process, found as any installed package is: a
distribution on the path (a ``.dist-info`` folder) whose entry points are broken in the
ways a real plug-in can be. The in-process tests are in tests/unit/test_plugins.py."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import daq
from tests.support import PYTHON

SIDECAR = '''
import os
from pathlib import Path

Path(os.environ["SIDECAR_IMPORTED"]).write_text("imported")


class Sidecar:
    """Steps ten times, then raises."""

    settings_used = ("input_limit",)

    def __init__(self, settings):
        self.ticks = 0

    def compute(self, reference, measurement):
        import numpy as np
        from controllers import Command

        self.ticks += 1
        if self.ticks > 10:
            raise KeyError("gain")
        return Command(np.array([0.3, 0.3]), np.array([0.3, 0.3]))

    def update(self, applied):
        pass

    def reset(self):
        pass

    def describe(self):
        return {"name": "sidecar"}
'''


def sidecar_package(site: Path) -> None:
    """``daq-sidecar 1.0``: one working-then-failing controller, one that cannot import."""
    info = site / "daq_sidecar-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: daq-sidecar\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        "[daq.controllers]\nsidecar = daq_sidecar:Sidecar\nghost = daq_sidecar_gone:Ghost\n"
    )
    (site / "daq_sidecar.py").write_text(SIDECAR)


def daq_process(tmp_path: Path, *args: str | Path) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(tmp_path / "site"), os.environ.get("PYTHONPATH", "")]),
        "SIDECAR_IMPORTED": str(tmp_path / "imported"),
        "COLUMNS": "200",
    }
    return subprocess.run(
        [PYTHON, "-m", "daq", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
        check=False,
    )


def test_broken_plugins_break_nothing_else_and_fail_in_one_line(tmp_path: Path) -> None:
    sidecar_package(tmp_path / "site")
    imported = tmp_path / "imported"

    top = daq_process(tmp_path, "--help")
    assert top.returncode == 0 and "controllers" in top.stdout, top.stderr
    run_help = daq_process(tmp_path, "run", "--help")
    assert run_help.returncode == 0, run_help.stderr
    assert "ghost|sidecar>" in run_help.stdout  # offered, by name only
    assert not imported.exists()  # listing names imports no plug-in

    listed = daq_process(tmp_path, "controllers")
    assert listed.returncode == 1
    assert listed.stderr.splitlines() == [
        "error: controller plug-in 'ghost' from daq-sidecar 1.0: 'daq_sidecar_gone:Ghost' "
        "failed to import: ModuleNotFoundError: No module named 'daq_sidecar_gone'"
    ]
    assert "sidecar daq-sidecar 1.0 (plug-in)" in {
        " ".join(line.split()) for line in listed.stdout.splitlines()
    }
    assert "svd-hanus" in listed.stdout and "Traceback" not in listed.stderr

    ghost = daq_process(tmp_path, "run", "-c", "ghost", "-d", "1", "--out", tmp_path / "g.mcap")
    assert ghost.returncode == 1
    assert ghost.stderr.startswith("error: controller plug-in 'ghost' from daq-sidecar 1.0")
    assert ghost.stderr.count("\n") == 1 and not (tmp_path / "g.mcap").exists()

    out = tmp_path / "s.mcap"
    failed = daq_process(tmp_path, "run", "-c", "sidecar", "-d", "1", "-q", "--out", out)
    assert failed.returncode == 1
    assert failed.stderr.splitlines() == [
        "error: trial ended early (fail): controller plug-in 'sidecar' from daq-sidecar 1.0: "
        f"compute() raised KeyError: 'gain'; recording kept: {out}"
    ]
    frame = daq.load(out)
    assert frame.attrs["complete"] and len(frame) == 10
    assert frame.attrs["trial"]["controller_package"] == {"name": "daq-sidecar", "version": "1.0"}
    assert [e["kind"] for e in frame.attrs["events"]][-2:] == ["actuators", "stop"]

    other = daq_process(tmp_path, "run", "-c", "diag-pi", "-d", "1", "-q", "--out", tmp_path)
    assert other.returncode == 0, other.stderr
