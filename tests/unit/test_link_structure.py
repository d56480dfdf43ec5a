"""Where the link's pieces live: the wire protocol stands alone, the host's side is a driver,
each mapping exists once, and no driver reads the environment."""

from __future__ import annotations

import ast
import importlib.util
import math
from pathlib import Path

import numpy as np

from daq.sim.model import coil_duties, pair_duties

PACKAGE = Path(__file__).resolve().parents[2] / "daq"


def test_the_host_side_of_the_link_is_a_driver() -> None:
    assert importlib.util.find_spec("daq.link.host") is None
    from daq.drivers.link import LinkDriver, Transport  # noqa: F401


def definitions(name: str) -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        found += [
            f"{path.relative_to(PACKAGE.parent)}:{node.lineno}"
            for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef) and node.name.startswith(name)
        ]
    return found


def test_coil_duties_exists_once_for_one_command_and_for_a_series() -> None:
    assert [where.split(":")[0] for where in definitions("coil_duties")] == ["daq/sim/model.py"]
    np.testing.assert_array_equal(coil_duties(np.array([0.5, -0.25])), [0.5, 0.0, 0.0, 0.25])
    series = coil_duties(np.array([[0.5, -0.25], [-1.0, 1.0]]))
    np.testing.assert_array_equal(series, [[0.5, 0.0, 0.0, 0.25], [0.0, 1.0, 1.0, 0.0]])


def test_the_float_form_of_the_coil_mapping_is_the_array_form() -> None:
    grid = np.linspace(-1.0, 1.0, 41)
    for u1 in grid:
        for u2 in grid:
            expected = coil_duties(np.array([u1, u2]))
            assert list(pair_duties(float(u1), float(u2))) == expected.tolist()
    assert all(math.isnan(d) for d in pair_duties(math.nan, math.nan))  # as numpy does
    assert np.isnan(coil_duties(np.array([math.nan, math.nan]))).all()


def test_no_driver_reads_the_environment() -> None:
    for path in sorted((PACKAGE / "drivers").rglob("*.py")):
        source = path.read_text(encoding="utf-8")
        assert "os.environ" not in source and "getenv" not in source, path
