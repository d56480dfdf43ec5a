"""The golden recordings in data/golden: replays and re-runs must match them."""

from __future__ import annotations

import json

from daq.trial.golden import EXPECTED_FILE, golden_specs
from tests.support import REPO

GOLDEN = REPO / "data" / "golden"


def test_the_golden_set_is_complete() -> None:
    expected = json.loads((GOLDEN / EXPECTED_FILE).read_text())
    assert sorted(expected) == sorted(golden_specs())
    for name in expected:
        assert (GOLDEN / f"{name}.mcap").is_file()


def test_the_golden_recordings_are_unchanged(cli) -> None:
    result = cli("golden", "check", GOLDEN)
    assert result.code == 0, result.out + result.err


def test_a_one_percent_gain_change_is_caught_by_name(cli) -> None:
    result = cli("golden", "check", GOLDEN, "--perturb-kp", "1.01")
    assert result.code == 1
    changed = [line for line in result.out.splitlines() if line.startswith("changed: ")]
    # Every closed-loop controller is caught, naming the recording and the field.
    for controller in ("svd-hanus", "svd-pi", "diag-pi"):
        assert any(f"{controller}_step: u" in line for line in changed), changed
        assert any(f"{controller}_figure8: yaw_error_deg" in line for line in changed), changed
    # Open loop has no K_P: nothing about it may change.
    assert not any("open-loop" in line for line in changed)
    assert "daq golden update" in result.err
