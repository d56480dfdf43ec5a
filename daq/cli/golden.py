"""``daq golden check|update``: the golden recordings in data/golden."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from daq.core.errors import GoldenMismatchError

app = typer.Typer(
    help="Check the controllers and the simulator against the golden recordings.",
    no_args_is_help=True,
)

FOLDER = Path("data/golden")


@app.command()
def check(
    folder: Annotated[
        Path, typer.Argument(help="The golden recordings and expected.json.")
    ] = FOLDER,
    perturb_kp: Annotated[
        float,
        typer.Option(help="Multiply every K_P by this factor, to see what a changed gain reports."),
    ] = 1.0,
) -> None:
    """Replay every golden recording and re-run its trial; fail on any change."""
    from daq.trial.golden import check as run_check

    findings = run_check(folder, kp_scale=perturb_kp)
    for finding in findings:
        print(f"changed: {finding}")
    if findings:
        names = sorted({f.recording for f in findings})
        raise GoldenMismatchError(
            f"{len(findings)} change(s) in {len(names)} golden recording(s) ({', '.join(names)}); "
            "if intended, run `daq golden update` and commit the result"
        )
    print(f"golden recordings in {folder}: commands and report values unchanged")


@app.command()
def update(
    folder: Annotated[
        Path, typer.Argument(help="Where to write the recordings and expected.json.")
    ] = FOLDER,
) -> None:
    """Regenerate the golden recordings and their expected report values."""
    from daq.trial.golden import update as run_update

    expected = run_update(folder)
    print(f"wrote {len(expected)} golden recordings and {folder / 'expected.json'}")
