"""CI sessions. ``nox -s tests`` is what the README and .ci/run run; ``nox -l`` lists all."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import nox

nox.options.default_venv_backend = "uv|virtualenv"
nox.options.sessions = ["tests", "slow", "lint", "docs"]
nox.options.reuse_venv = "yes"

HERE = Path(__file__).parent

EXAMPLE_PLUGIN = "tests/plugins/daq-example-controller"
"""The controller plug-in the tests run through the entry-point machinery (docs/plugins.md)."""


def paper_data() -> Path:
    """The lab's raw logs: $DAQ_PAPER_DATA, else ../shared/paper-data beside the checkout."""
    return Path(os.environ.get("DAQ_PAPER_DATA", HERE.parent / "shared" / "paper-data"))


@nox.session
def tests(session: nox.Session) -> None:
    """The test suite, unit and system (the paper-data and golden checks included), but for
    the tests marked ``slow``: ``nox -s slow`` runs those, and CI runs both sessions."""
    session.install("-e", ".[test]", "-e", EXAMPLE_PLUGIN)
    session.run("pytest", "-m", "not slow", *session.posargs)


@nox.session
def slow(session: nox.Session) -> None:
    """The tests marked ``slow``: the fits of the lab's logs, the LMI sweeps, Dask clusters."""
    session.install("-e", ".[test]", "-e", EXAMPLE_PLUGIN)
    session.run("pytest", "-m", "slow", *session.posargs)


@nox.session(default=False)
def unit(session: nox.Session) -> None:
    """The unit tests only (``tests/unit/``, in-process on the virtual clock): quick."""
    session.install("-e", ".[test]", "-e", EXAMPLE_PLUGIN)
    session.run("pytest", "-m", "not system and not slow", *session.posargs)


@nox.session
def lint(session: nox.Session) -> None:
    """ruff, mypy (strict) and the import-layer contracts."""
    session.install("-e", ".[lint]")
    session.run("ruff", "check", ".")
    session.run("ruff", "format", "--check", ".")
    session.run("mypy")
    session.run("lint-imports")


@nox.session
def docs(session: nox.Session) -> None:
    """The documentation site (``mkdocs.yml``), built strictly into ``site/``: a broken
    link, reference or figure fails (``docs/hooks/figures.py`` renders the figures)."""
    session.install("-e", ".[docs]")
    session.run("mkdocs", "build", "--strict", *session.posargs, env={"NO_MKDOCS_2_WARNING": "1"})


@nox.session(default=False)
def replay(session: nox.Session) -> None:
    """Replay and re-run the golden recordings in data/golden; fail on any change (on demand:
    ``tests`` runs the same check in tests/unit/test_golden.py)."""
    session.install("-e", ".")
    session.run("daq", "golden", "check", "data/golden", *session.posargs)


@nox.session(default=False)
def paper(session: nox.Session) -> None:
    """Recompute the paper's Table 1 and step errors from its raw logs, and compare (on
    demand: ``tests`` runs tests/unit/test_paper.py too)."""
    source = paper_data()
    if not (source / "trajectories").is_dir():
        session.skip(f"the paper's raw logs are not at {source} (set DAQ_PAPER_DATA)")
    session.install("-e", ".[test]")
    session.run("pytest", "tests/unit/test_paper.py", "-v", env={"DAQ_PAPER_DATA": str(source)})
    with tempfile.TemporaryDirectory() as folder:
        session.run("daq", "import-paper", str(source), "--out", folder, silent=True)
        session.run("daq", "report", folder, "--paper")


@nox.session(default=False)
def bench(session: nox.Session) -> None:
    """Speed and memory benchmarks (on demand; prints the machine and the date)."""
    session.install("-e", ".")
    session.run("python", "-m", "benchmarks", *session.posargs)


ARM_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi")


@nox.session
def firmware(session: nox.Session) -> None:
    """The limb's firmware in C: host build, C unit tests and sanitizer fuzz, the tests
    against the Python emulator and daq run, and the Cortex-M4F cross-compile with its size."""
    import shutil

    for tool in ("cmake", "cc"):
        if shutil.which(tool) is None:
            session.error(f"the firmware needs {tool}, which is not on PATH")
    session.install("-e", ".[test]")
    build = Path(session.create_tmp()) / "firmware-host"
    generator = ["-G", "Ninja"] if shutil.which("ninja") else []
    session.run("cmake", "-S", "firmware", "-B", str(build), *generator, external=True)
    session.run("cmake", "--build", str(build), external=True)
    # The C unit tests, then the million-frame fuzz, both under AddressSanitizer and UBSan.
    session.run("ctest", "--test-dir", str(build), "-V", external=True)
    # `nox -s firmware -- --c-only` leaves the Python-side firmware tests to `nox -s tests`
    # (CI runs both sessions, and runs each test once).
    pytest_args = [arg for arg in session.posargs if arg != "--c-only"]
    if "--c-only" not in session.posargs:
        session.run(
            "pytest",
            "tests/system/test_firmware.py",
            "tests/unit/test_export.py",
            *pytest_args,
            env={"DAQ_FIRMWARE_BUILD": str(build)},
        )
    if shutil.which("arm-none-eabi-gcc") is None and shutil.which("apt-get") and os.geteuid() == 0:
        session.log(f"arm-none-eabi-gcc is missing: installing {' '.join(ARM_PACKAGES)}")
        install = ("apt-get", "install", "-y", "-q", "--no-install-recommends", *ARM_PACKAGES)
        session.run(*install, external=True, success_codes=[0, 100])
        if shutil.which("arm-none-eabi-gcc") is None:  # no package lists yet: fetch them once
            session.run("apt-get", "update", "-q", external=True, success_codes=[0, 100])
            session.run(*install, external=True, success_codes=[0, 100])
    if shutil.which("arm-none-eabi-gcc") is None:
        session.warn(
            "skipping the Cortex-M4F build: arm-none-eabi-gcc is not installed and could not "
            f"be installed here (Debian: apt-get install {' '.join(ARM_PACKAGES)})"
        )
        return
    arm = Path(session.create_tmp()) / "firmware-arm"
    session.run("sh", "firmware/arm/build.sh", str(arm), external=True)
