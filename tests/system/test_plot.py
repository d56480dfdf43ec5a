"""``daq plot``: real PNG, SVG and PDF files from short simulated recordings.

Here, a plot in a fresh interpreter (the rest is in ``tests/unit/test_plot.py``); the
recordings are the ``recordings`` fixture of ``tests/conftest.py``.
"""

from __future__ import annotations

import os
import subprocess
import textwrap

from tests.support import PYTHON, REPO, png_size


def test_matplotlib_loads_only_for_a_plot_and_never_opens_a_window(recordings, tmp_path) -> None:
    out = tmp_path / "trial.png"
    script = textwrap.dedent(
        f"""
        import sys
        from daq.cli import main
        assert "matplotlib" not in sys.modules, "daq's CLI imported matplotlib at start-up"
        try:
            main(["plot", {str(recordings["figure8"])!r}, "-o", {str(out)!r}])
        except SystemExit as exc:
            assert not exc.code, exc.code
        assert "matplotlib" in sys.modules
        assert "matplotlib.pyplot" not in sys.modules, "pyplot (and a GUI backend) was used"
        """
    )
    # A GUI backend asked for and no display: pyplot would fail; the Agg canvas does not care.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MPLBACKEND"] = "tkagg"
    done = subprocess.run(
        [PYTHON, "-c", script], cwd=REPO, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    png_size(out)
