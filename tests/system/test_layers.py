"""The import-linter layers contracts are exhaustive: they catch a new package or core
module that has no layer, and an import that goes up the layers."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def lint_copy(tmp_path: Path, change: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """lint-imports on a copy of the packages with ``change`` (path: text appended) made."""
    for package in ("daq", "controllers"):
        shutil.copytree(
            REPO / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    for name, text in change.items():
        path = tmp_path / name
        path.write_text((path.read_text() if path.exists() else "") + text)
    env = os.environ | {"PYTHONPATH": str(tmp_path)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


pytestmark = pytest.mark.skipif(not LINT_IMPORTS.exists(), reason="import-linter is not installed")


def test_the_packages_as_they_are_keep_every_contract(tmp_path: Path) -> None:
    result = lint_copy(tmp_path, {})
    assert result.returncode == 0, result.stdout + result.stderr
    assert "The packages of daq are its layers KEPT" in result.stdout


def test_a_new_module_without_a_layer_is_caught(tmp_path: Path) -> None:
    result = lint_copy(tmp_path, {"daq/stray.py": '"""A module nobody gave a layer."""\n'})
    assert result.returncode != 0
    assert "The packages of daq are its layers" in result.stdout
    assert "stray" in result.stdout


def test_a_new_core_module_without_a_layer_is_caught(tmp_path: Path) -> None:
    result = lint_copy(tmp_path, {"daq/core/stray.py": '"""A core module with no layer."""\n'})
    assert result.returncode != 0
    assert "The core's modules are layered BROKEN" in result.stdout
    assert "stray" in result.stdout


@pytest.mark.parametrize(
    ("module", "line"),
    [
        ("daq/core/safety.py", "\nfrom daq.trial.spec import TrialSpec  # noqa\n"),
        ("daq/link/framing.py", "\ndef _late() -> None:\n    import daq.drivers  # noqa\n"),
        ("daq/recording/reader.py", "\nimport daq.analysis.report  # noqa\n"),
    ],
    ids=["safety imports the trial", "the link imports a driver lazily", "recording to report"],
)
def test_an_import_up_the_layers_is_caught(tmp_path: Path, module: str, line: str) -> None:
    result = lint_copy(tmp_path, {module: line})
    assert result.returncode != 0, result.stdout
    assert "The packages of daq are its layers BROKEN" in result.stdout
