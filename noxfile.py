"""CI sessions. ``nox -s tests`` is what the README and .ci/run run; ``nox -l`` lists all."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import nox

nox.options.default_venv_backend = "uv|virtualenv"
nox.options.sessions = ["tests", "lint", "replay", "paper"]
nox.options.reuse_venv = "yes"

HERE = Path(__file__).parent


def paper_data() -> Path:
    """The lab's raw logs: $DAQ_PAPER_DATA, else ../shared/paper-data beside the checkout."""
    return Path(os.environ.get("DAQ_PAPER_DATA", HERE.parent / "shared" / "paper-data"))


@nox.session
def tests(session: nox.Session) -> None:
    """The test suite (includes the paper-data and golden-recording checks)."""
    session.install("-e", ".[test]")
    session.run("pytest", *session.posargs)


@nox.session
def lint(session: nox.Session) -> None:
    """ruff, mypy (strict) and the import-layer contracts."""
    session.install("-e", ".[lint]")
    session.run("ruff", "check", ".")
    session.run("ruff", "format", "--check", ".")
    session.run("mypy")
    session.run("lint-imports")


@nox.session
def replay(session: nox.Session) -> None:
    """Replay and re-run the golden recordings in data/golden; fail on any change."""
    session.install("-e", ".")
    session.run("daq", "golden", "check", "data/golden", *session.posargs)


@nox.session
def paper(session: nox.Session) -> None:
    """Recompute the paper's Table 1 and step errors from its raw logs, and compare."""
    source = paper_data()
    if not (source / "trajectories").is_dir():
        session.skip(f"the paper's raw logs are not at {source} (set DAQ_PAPER_DATA)")
    session.install("-e", ".[test]")
    session.run("pytest", "tests/test_paper.py", "-v", env={"DAQ_PAPER_DATA": str(source)})
    with tempfile.TemporaryDirectory() as folder:
        session.run("daq", "import-paper", str(source), "--out", folder, silent=True)
        session.run("daq", "report", folder, "--paper")


@nox.session(default=False)
def bench(session: nox.Session) -> None:
    """Speed and memory benchmarks (on demand; prints the machine and the date)."""
    session.install("-e", ".")
    session.run("python", "-m", "benchmarks", *session.posargs)
