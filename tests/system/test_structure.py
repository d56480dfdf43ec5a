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
