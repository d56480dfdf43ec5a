from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

import daq
from daq.core.errors import RecordingError
from daq.recording.schema import SAMPLE_FIELDS
from daq.trial.spec import TrialSpec, run_trial


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "trial.mcap"
    run_trial(TrialSpec(duration_s=12.0), path)
    return path


def test_every_tick_is_recorded_with_all_fields(recording: Path) -> None:
    frame = daq.load(recording)
    assert len(frame) == 1200
    assert list(frame.columns) == [name for name, *_ in SAMPLE_FIELDS]
    np.testing.assert_allclose(frame["time_s"], np.arange(1200) / 100.0)
    assert frame.attrs["complete"] is True
    assert frame.attrs["outcome"]["exit_status"] == "success"


def test_the_standard_ros2_decoder_reads_what_we_load(recording: Path) -> None:
    frame = daq.load(recording)
    with open(recording, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [msg for _, _, _, msg in reader.iter_decoded_messages(topics=["/daq/sample"])]
    assert len(decoded) == len(frame)
    for name, *_ in SAMPLE_FIELDS:
        np.testing.assert_array_equal(
            np.array([getattr(m, name) for m in decoded]), frame[name].to_numpy()
        )


def test_trial_metadata_is_complete(recording: Path) -> None:
    trial = daq.load(recording).attrs["trial"]
    assert trial["spec"]["controller"] == "svd-hanus"
    assert trial["controller"]["discretisation"] == "tustin"
    # The simulated limb's default controller model: the lab's, as calibrated.
    assert trial["spec"]["plant_units"] == "calibrated"
    assert trial["controller"]["plant"]["units"] == "identified"
    assert trial["driver"]["plant"]["actuators"]["cooling_time_s"] > 0
    assert trial["reference"]["kind"] == "figure8"
    assert {"numpy", "mcap", "control", "python"} <= set(trial["versions"])
    assert trial["git_revision"]
    assert "skip" in trial["loop"]["overrun_policy"]
    # The spec alone is enough to run the trial again.
    assert TrialSpec.from_mapping(trial["spec"]) == TrialSpec(duration_s=12.0)


def test_chunks_are_flushed_at_least_every_trial_second(recording: Path) -> None:
    with open(recording, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) >= 12
    spans = [(c.message_end_time - c.message_start_time) / 1e9 for c in chunks]
    assert max(spans) <= 1.0 + 1e-6


def test_missing_not_mcap_and_corrupt_files_are_clear_errors(
    recording: Path, tmp_path: Path
) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        daq.load(tmp_path / "absent.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        daq.load(text)
    # Damage the samples themselves: the middle of the first chunk (chunks carry a CRC).
    with open(recording, "rb") as f:
        first = make_reader(f).get_summary().chunk_indexes[0]  # type: ignore[union-attr]
    damaged = tmp_path / "damaged.mcap"
    data = bytearray(recording.read_bytes())
    middle = first.chunk_start_offset + first.chunk_length // 2
    data[middle : middle + 64] = bytes(64)
    damaged.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="corrupt"):
        daq.load(damaged)


def test_an_existing_file_is_never_replaced_unless_asked(tmp_path: Path) -> None:
    from daq.recording.writer import McapRecorder

    path = tmp_path / "taken.mcap"
    path.write_bytes(b"someone else's")
    with pytest.raises(RecordingError, match="exists"):
        McapRecorder(path).start({})
    assert path.read_bytes() == b"someone else's"


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full to fill a disk")
def test_a_full_disk_is_one_clear_error(cli, tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    full.symlink_to("/dev/full")
    result = cli("run", "-d", "2", "--out", full, "--overwrite", "-q")
    assert result.code == 1 and "Traceback" not in result.err
    assert result.err.strip() == f"error: {full}: cannot be written: No space left on device"


def test_a_recording_under_a_file_names_the_file_not_an_existing_recording(
    tmp_path: Path,
) -> None:
    """The folder cannot be made because a file stands in its place: that is what is wrong,
    not that the recording "exists"."""
    from daq.recording.writer import McapRecorder

    blocker = tmp_path / "notes.txt"
    blocker.write_text("mine")
    for path in (blocker / "x.mcap", blocker / "deeper" / "x.mcap"):
        with pytest.raises(RecordingError, match=rf"{blocker} is a file, not a folder"):
            McapRecorder(path).start({})
    assert blocker.read_text() == "mine"
