"""One error tree, typed choices, strict specs."""

from __future__ import annotations


def test_the_cli_starts_without_the_heavy_libraries() -> None:
    import subprocess
    import sys

    heavy = ["control", "cvxpy", "scipy", "matplotlib", "controllers", "msgspec"]
    code = f"import sys, daq.cli; print(','.join(m for m in {heavy!r} if m in sys.modules))"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert result.stdout.strip() == "", f"imported at CLI start: {result.stdout.strip()}"


def test_a_dry_run_reads_no_recording() -> None:
    """``daq run --dry-run`` checks and prints a spec: the report and the recording reader
    (mcap, pandas) are for a trial that ran."""
    import subprocess
    import sys

    unused = ["daq.analysis.report", "daq.recording.reader", "mcap", "pandas", "scipy"]
    code = (
        "import contextlib, io, sys\n"
        "from daq.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    main(['run', '--dry-run'])\n"
        f"print(','.join(m for m in {unused!r} if m in sys.modules))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert result.stdout.strip() == "", f"imported by a dry run: {result.stdout.strip()}"
