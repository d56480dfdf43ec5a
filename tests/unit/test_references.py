from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daq.core.csvfile import read_numeric_csv
from daq.core.errors import ConfigError, InputFileError
from daq.core.references import Circle, Figure8, HeldCommands, PaperTrajectory, Step, make_reference

PAPER_COMMAND_FILES = {
    "patrick_traj_4.csv": 120.0,
    "patrick_traj-8-3.csv": 60.0,
    "patrick_traj_30sec.csv": 30.0,
    "patrick_traj_15sec.csv": 15.0,
}


def test_step_and_its_window() -> None:
    step = Step(amplitude_deg=30.0, on_s=6.18, off_s=16.78, window_start_s=6.4)
    assert list(step(6.0)) == [0.0, 0.0]
    assert list(step(6.18)) == [30.0, 30.0]
    assert list(step(16.78)) == [0.0, 0.0]
    assert step.window == (6.4, 16.78)
    assert Step().window == pytest.approx((6.4, 16.8))
    with pytest.raises(ConfigError):
        Step(on_s=5.0, off_s=4.0)


@pytest.mark.parametrize("ref", [Figure8(), Circle()])
def test_periodic_references_start_at_rest_and_reach_their_amplitude(ref: Figure8 | Circle) -> None:
    np.testing.assert_allclose(ref(0.0), [0.0, 0.0], atol=1e-12)
    samples = np.array([ref(t) for t in np.arange(0, 40, 0.01)])
    assert np.abs(samples).max() == pytest.approx(45.0, rel=1e-3)


def test_paper_trajectory_passes_through_its_waypoints() -> None:
    ref = PaperTrajectory(period_s=60.0, hold_s=0.0)
    for i, (yaw, pitch) in enumerate(
        [(0, 0), (-50, 0), (-90, -90), (0, -90), (90, 0), (90, 0), (0, 0)]
    ):
        np.testing.assert_allclose(ref(i * 10.0), [yaw, pitch], atol=1e-9)
    np.testing.assert_allclose(ref(75.0), [0.0, 0.0])


@pytest.mark.parametrize(("name", "period"), PAPER_COMMAND_FILES.items())
def test_paper_reference_reproduces_the_lab_command_files(
    paper_data: Path, name: str, period: float
) -> None:
    commands = read_numeric_csv(
        paper_data / "trajectories" / name, ("time_s", "yaw_deg", "pitch_deg")
    )
    ref = PaperTrajectory(period_s=period)
    worst = max(float(np.abs(ref(row[0]) - row[1:]).max()) for row in commands)
    assert worst < 0.05


def test_held_commands_hold_until_the_next_row(tmp_path: Path) -> None:
    path = tmp_path / "cmd.csv"
    path.write_text("time_s,yaw_deg,pitch_deg\n0.5,10,20\n1.0,-5,0\n")
    ref = make_reference(str(path))
    assert isinstance(ref, HeldCommands)
    np.testing.assert_array_equal(ref(0.2), [0, 0])
    np.testing.assert_array_equal(ref(0.5), [10, 20])
    np.testing.assert_array_equal(ref(0.99), [10, 20])
    np.testing.assert_array_equal(ref(5.0), [-5, 0])


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "no data rows"),
        ("0,1\n", "expected 3 columns"),
        ("0,1,2\n0.1,x,2\n", "yaw_deg is not a number"),
        ("0,1,2\n0.2,1,2\n0.1,1,2\n", "must increase"),
        ("0,1,nan\n", "not finite"),
    ],
)
def test_malformed_command_files_name_file_and_line(
    tmp_path: Path, content: str, message: str
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(InputFileError, match=message) as info:
        make_reference(str(path))
    assert str(path) in str(info.value)


def test_missing_command_file_and_unknown_names(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="no such file"):
        make_reference(str(tmp_path / "absent.csv"))
    with pytest.raises(ConfigError, match="step, figure8, circle, paper"):
        make_reference("spiral")
    with pytest.raises(ConfigError, match="positive"):
        make_reference("figure8", period_s=0.0)
