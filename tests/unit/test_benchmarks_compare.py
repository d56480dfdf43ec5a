"""``python -m benchmarks compare A B``: two result files side by side, figures matched by
name with the ratio B / A, whichever form the figures take; a file that cannot be read is
one clear line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from benchmarks.__main__ import main
from benchmarks.compare import figures, side_by_side

ABOUT = {"machine": "AMD EPYC, 2 cores", "load_after": "load average 1.00, 1.00, 1.00"}


def _write(path: Path, record: dict[str, Any]) -> Path:
    path.write_text(json.dumps(record), encoding="utf-8")
    return path


def _row(lines: list[str], name: str) -> list[str]:
    return next(line for line in lines if line.startswith(f"{name} ")).split()


def test_figures_of_the_same_name_are_set_side_by_side_with_the_ratio(tmp_path: Path) -> None:
    a = _write(
        tmp_path / "trial-20260101-0900.json",
        {
            "benchmark": "trial", "commit": "aaaaaaa", **ABOUT,
            "figures": [
                {"name": "tick", "value": 40.0, "unit": "us", "note": ""},
                {"name": "only-in-a", "value": 3.0, "unit": "s", "note": ""},
            ],
        },
    )  # fmt: skip
    b = _write(
        tmp_path / "trial-20260102-0900.json",
        {
            "benchmark": "trial", "commit": "bbbbbbb", **ABOUT,
            "figures": [
                {"name": "only-in-b", "value": 1.0, "unit": "MB", "note": ""},
                {"name": "tick", "value": 30.0, "unit": "us", "note": ""},
            ],
        },
    )  # fmt: skip
    lines = side_by_side(a, b)
    assert lines[0].startswith("A: trial-20260101-0900.json: trial, ") and "aaaaaaa" in lines[0]
    assert "bbbbbbb" in lines[1]
    assert _row(lines, "tick") == ["tick", "40", "30", "0.75×", "us"]
    assert _row(lines, "only-in-a") == ["only-in-a", "3", "-", "-", "s"]
    assert _row(lines, "only-in-b") == ["only-in-b", "-", "1", "-", "MB"]


def test_a_benchmarks_own_record_is_compared_by_each_figures_place(tmp_path: Path) -> None:
    record = {
        "benchmark": "soak", "commit": "c", **ABOUT,
        "figures": {"samples_lost": 0, "rss_end_mb": 50.0, "rt_priority": True, "reason": "x"},
        "rows": [{"p99_ms": 2.0}, {"p99_ms": 4.0}],
    }  # fmt: skip
    assert figures(record) == {
        "figures.samples_lost": (0.0, ""),
        "figures.rss_end_mb": (50.0, ""),
        "rows[0].p99_ms": (2.0, ""),
        "rows[1].p99_ms": (4.0, ""),
    }
    a = _write(tmp_path / "a.json", record)
    later = {**record, "figures": {"samples_lost": 0, "rss_end_mb": 55.0}, "rows": []}
    b = _write(tmp_path / "b.json", later)
    lines = side_by_side(a, b)
    assert _row(lines, "figures.rss_end_mb")[1:4] == ["50", "55", "1.1×"]
    assert _row(lines, "figures.samples_lost")[1:4] == ["0", "0", "="]
    assert _row(lines, "rows[1].p99_ms")[1:4] == ["4", "-", "-"]


def test_the_command_prints_them(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    one = {"benchmark": "x", "figures": [{"name": "t", "value": 2.0, "unit": "s"}]}
    two = {"benchmark": "x", "figures": [{"name": "t", "value": 5.0, "unit": "s"}]}
    main(["compare", str(_write(tmp_path / "1.json", one)), str(_write(tmp_path / "2.json", two))])
    assert _row(capsys.readouterr().out.splitlines(), "t") == ["t", "2", "5", "2.5×", "s"]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "no such result file"),
        ("{not json", "not JSON"),
        ("[1, 2]", "not a result file"),
    ],
)
def test_a_file_that_cannot_be_read_is_one_clear_line(
    tmp_path: Path, content: str | None, message: str
) -> None:
    bad = tmp_path / "bad.json"
    if content is not None:
        bad.write_text(content, encoding="utf-8")
    good = _write(tmp_path / "good.json", {"figures": [{"name": "t", "value": 1.0}]})
    with pytest.raises(SystemExit) as exited:
        main(["compare", str(good), str(bad)])
    assert str(exited.value).startswith(f"error: {bad}: {message}")
    assert "\n" not in str(exited.value)


def test_compare_takes_two_files() -> None:
    with pytest.raises(SystemExit, match="compare takes two result files"):
        main(["compare", "only-one.json"])
