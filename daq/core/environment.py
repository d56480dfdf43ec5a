"""What a recording says about the software that made it."""

from __future__ import annotations

import platform
import subprocess
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

PACKAGES = ("daq", "numpy", "scipy", "control", "mcap", "pandas", "bleak", "pyserial")


@cache
def versions() -> dict[str, str]:
    found = {"python": platform.python_version()}
    for package in PACKAGES:
        try:
            found[package] = version(package)
        except PackageNotFoundError:
            found[package] = "not installed"
    return found


def _git(here: Path, *args: str) -> str | None:
    try:
        result = subprocess.run(
            ["git", "-C", str(here), *args], capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return result.stdout.strip() if result.returncode == 0 and result.stdout.strip() else None


@cache
def git_revision() -> str:
    """This source tree's commit (``-dirty`` if modified), or ``unknown``: when daq is
    installed from a wheel, a repository around it (a user's project) is not ours."""
    here = Path(__file__).resolve().parent
    top = _git(here, "rev-parse", "--show-toplevel")
    if (
        top is None
        or (Path(top) / "daq" / "core" / "environment.py").resolve() != Path(__file__).resolve()
    ):
        return "unknown"
    return _git(here, "describe", "--always", "--dirty", "--abbrev=40") or "unknown"
