"""``daq export controller``: the firmware's controller header, read back and checked against
the host's controller; bad input is one clear line and leaves nothing behind."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from controllers import ControllerSettings, DiscretePI, PlantModel, make_controller
from daq.emulator.export import build, header, parse_header
from tests.support import CliResult

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_HEADER = ROOT / "firmware" / "controller" / "default.h"


def export(cli: Callable[..., CliResult], *args: str | Path) -> CliResult:
    return cli("export", "controller", *args)


def test_the_header_holds_the_hosts_matrices_exactly(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    out = tmp_path / "controller.h"
    result = export(cli, "-c", "svd-hanus", "--kp", "0.5", "--ki", "1.5", "--out", out)
    assert result.code == 0, result.err
    assert f"wrote {out}: svd-hanus, K_P 0.5, K_I 1.5" in result.err
    values = parse_header(out.read_text())
    host = make_controller("svd-hanus", ControllerSettings(kp=0.5, ki=1.5))
    assert isinstance(host, DiscretePI)
    for name, matrix in (("A", host.a), ("B", host.b), ("C", host.c), ("D", host.d)):
        np.testing.assert_array_equal(values[name], matrix)  # bit for bit, not approximately
    np.testing.assert_array_equal(values["H"], host.h)
    assert values["KP_MILLI"] == "500" and values["KI_MILLI"] == "1500"
    assert values["RATE_MILLIHZ"] == "100000u"
    assert values["SATURATION"] == "FW_SATURATION_PRESERVE_DIRECTION"
    assert values["ANTI_WINDUP"] == "1"
    settings = values["SETTINGS"]
    assert '"pi_law":"kp*(1 + ki/s)"' in settings and '"units":"si"' in settings
    text = out.read_text()
    assert "daq export controller -c svd-hanus --kp 0.5 --ki 1.5 --rate 100" in text
    assert re.search(r"by daq \S+, control \S+, numpy \S+", text)


def test_every_pi_variant_exports_with_its_own_law() -> None:
    cases = [
        ("svd-pi", ControllerSettings(kp=2.0, ki=1.5, rate_hz=50, discretisation="zoh")),
        (
            "diag-pi",
            ControllerSettings(
                kp=0.5, ki=1.5, pi_form="parallel", plant=PlantModel(units="lab-mm", axes="paper")
            ),
        ),
    ]
    for name, settings in cases:
        text = header(build(name, settings), versions={"daq": "x"}, command=["daq"])
        values = parse_header(text)
        host = make_controller(name, settings)
        assert isinstance(host, DiscretePI)
        np.testing.assert_array_equal(values["B"], host.b)
        np.testing.assert_array_equal(values["D"], host.d)
        np.testing.assert_array_equal(values["H"], np.zeros((2, 2)))  # no anti-windup
        assert values["ANTI_WINDUP"] == "0"
    assert parse_header(header(build(*cases[1]), versions={}, command=["daq"]))["SATURATION"] == (
        "FW_SATURATION_CLIP"
    )


FLOAT = re.compile(r"[-+]?(?:\d+\.\d*(?:[eE][-+]?\d+)?|\d+[eE][-+]?\d+)")
"""A double literal as the header writes it (repr): integers and text are left as they are."""


def _text_and_doubles(text: str) -> tuple[str, list[float]]:
    made_by = re.compile(r"^ \* by daq .*$", re.M)  # the versions that wrote it may differ
    text = made_by.sub("", text)
    return FLOAT.sub("<double>", text), [float(x) for x in FLOAT.findall(text)]


def test_the_committed_default_header_is_what_export_writes_now(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    """firmware/controller/default.h is generated: regenerate it if this fails.

    The text must match exactly and the doubles to 1e-12 relative (1e-15 absolute): the SVD
    behind them runs in the machine's LAPACK, whose kernels differ between CPUs in the last
    digit or two (a few ulp, 1e-16 relative; an entry that is rounding noise around zero,
    ~1e-18, may change sign). Any real change is far larger: the settings that make the
    matrices are whole milli-units, and 0.001 in K_P moves D by 5e-4 relative."""
    out = tmp_path / "default.h"
    assert export(cli, "--out", out).code == 0
    written, written_doubles = _text_and_doubles(out.read_text())
    committed, committed_doubles = _text_and_doubles(DEFAULT_HEADER.read_text())
    assert written == committed
    np.testing.assert_allclose(written_doubles, committed_doubles, rtol=1e-12, atol=1e-15)


def test_the_header_comparison_sees_a_change_in_the_last_meaningful_digit() -> None:
    """The tolerance above cannot hide a change of settings: K_P 2 against 2.001."""

    def doubles(kp: float) -> list[float]:
        text = header(build("svd-hanus", ControllerSettings(kp=kp)), versions={}, command=["daq"])
        return _text_and_doubles(text)[1]

    doubles_a, doubles_b = doubles(2.0), doubles(2.001)
    assert not np.allclose(doubles_a, doubles_b, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["-c", "open-loop"], "controller 'open-loop' cannot run on the firmware"),
        (["-c", "nonsense"], "controller 'nonsense' cannot run on the firmware"),
        (["--kp", "0.1234"], "--kp 0.1234 cannot be told to the limb"),
        (["--ki", "200"], "--ki 200 is outside what the firmware takes (0 to 100)"),
        (["--kp", "-1"], "--kp must be a finite non-negative number"),
        (["--kp", "0"], "K_P must be positive"),
        (["--rate", "0"], "--rate must be a positive number of Hz"),
        (["--rate", "100.0001"], "--rate 100.0001 is not a whole number of millihertz"),
        (["--rate", "2000"], "--rate 2000 is outside what the firmware takes (0.001 to 1000)"),
        (["--input-limit", "2"], "--input-limit is a duty in (0, 1]"),
        (["--pi-form", "weird"], "unknown PI form 'weird'"),
        (["--discretisation", "magic"], "unknown discretisation 'magic'"),
        (["--plant-units", "furlongs"], "unknown plant units 'furlongs'"),
        (["--plant-units", "identified"], "--plant-units identified needs --plant-matrix"),
        (["--plant-matrix", "1,2;3,4"], "--plant-matrix goes with --plant-units identified"),
        (
            ["--plant-units", "identified", "--plant-matrix", "1,2;3"],
            "--plant-matrix '1,2;3' must be four numbers",
        ),
        (["--plant-units", "identified", "--plant-matrix", "1,1;1,1"], "singular"),
        (["--pairing", "u3,u1"], "--pairing 'u3,u1'"),
    ],
)
def test_bad_settings_are_one_clear_line_and_write_nothing(
    cli: Callable[..., CliResult], tmp_path: Path, args: list[str], words: str
) -> None:
    out = tmp_path / "controller.h"
    result = export(cli, *args, "--out", out)
    assert result.code == 1
    lines = result.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0], result.err
    assert "Traceback" not in result.err
    assert list(tmp_path.iterdir()) == []


def test_an_unwritable_destination_is_one_line_and_an_old_header_survives(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    missing = export(cli, "--out", tmp_path / "no" / "such" / "c.h")
    assert missing.code == 1 and "the folder" in missing.err and "does not exist" in missing.err
    folder = export(cli, "--out", tmp_path)
    assert folder.code == 1 and "is a folder" in folder.err
    old = tmp_path / "controller.h"
    old.write_text("old")
    bad = export(cli, "--kp", "0.1234", "--out", old)
    assert bad.code == 1 and old.read_text() == "old"
    good = export(cli, "--kp", "0.5", "--out", old)
    assert good.code == 0 and "DAQ_CONTROLLER_KP_MILLI 500" in old.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["controller.h"]  # no temporary left


def test_without_out_the_header_goes_to_stdout(cli: Callable[..., CliResult]) -> None:
    result = export(cli, "-c", "svd-pi")
    assert result.code == 0
    assert result.out.startswith("/*\n * The svd-pi controller")
    assert "#define DAQ_CONTROLLER_ANTI_WINDUP 0" in result.out
