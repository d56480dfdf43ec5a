"""The house reads at a glance: its folders are its layers, drawn in docs/architecture.md as
the import contract has them, and no module or function is too long to read whole."""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

from tests.support import REPO

PACKAGE = REPO / "daq"
MODULE_LINES = 600
FUNCTION_LINES = 80


def product_modules() -> list[Path]:
    return sorted(path for path in PACKAGE.rglob("*.py") if "__pycache__" not in path.parts)


def layers() -> list[str]:
    config = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    contract = next(
        c for c in config["tool"]["importlinter"]["contracts"] if c.get("containers") == ["daq"]
    )
    return list(contract["layers"])


def test_daq_holds_at_most_fourteen_entries() -> None:
    entries = {p.name for p in PACKAGE.iterdir() if p.name != "__pycache__"}
    assert len(entries) <= 14, sorted(entries)


def test_the_contract_names_packages_and_the_drawing_shows_them_in_its_order() -> None:
    names = [name.strip() for layer in layers() for name in layer.split("|")]
    for name in names:
        if name not in ("testing", "__main__"):
            assert (PACKAGE / name / "__init__.py").is_file(), f"{name} is not a package"
    drawing = (REPO / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = drawing.split("```", 2)[1]
    # Each line of the drawing: the floor's packages, then (after a wide gap) what they are.
    floors = [re.split(r"\s{6,}", line.strip())[0] for line in block.splitlines() if line.strip()]
    drawn = [name.strip() for floor in floors for name in floor.split("|")]
    assert drawn == names, f"the drawing shows {drawn}, the contract {names}"


def test_no_module_is_over_six_hundred_lines() -> None:
    long = {
        str(path.relative_to(REPO)): lines
        for path in product_modules()
        if (lines := len(path.read_text(encoding="utf-8").splitlines())) > MODULE_LINES
    }
    assert long == {}


def test_no_function_is_over_eighty_lines() -> None:
    # The compiled kernel too: its tick is a few small jitted functions, inlined by numba.
    long = set()
    for path in product_modules():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > FUNCTION_LINES:
                    long.add((str(path.relative_to(REPO)), node.name))
    assert long == set(), sorted(long)
