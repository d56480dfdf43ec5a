"""TOML plans given as a file or as the name of one shipped with daq: schedules
(``daq.campaign.schedules``) and sweeps (``daq.campaign.sweeps``) are found and read the
same way."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from daq.core.errors import ConfigError, InputFileError


def shipped_plans(package: str) -> dict[str, str]:
    """The plans shipped in ``package`` by name, with their first comment line as a summary."""
    found = {}
    for entry in resources.files(package).iterdir():
        if entry.name.endswith(".toml"):
            first = entry.read_text(encoding="utf-8").splitlines()[0].lstrip("# ").strip()
            found[entry.name.removesuffix(".toml")] = first
    return dict(sorted(found.items()))


def read_plan(name_or_path: str, package: str, *, kind: str, missing: str) -> tuple[str, str, str]:
    """(text, name, source) of a ``.toml`` file or of the ``kind`` shipped in ``package``
    under that name. A name is a file only if it ends in ``.toml`` or is a file: a folder
    beside it with the same name (the checkout's ``controllers/``) does not hide a plan."""
    if name_or_path.endswith(".toml") or Path(name_or_path).is_file():
        path = Path(name_or_path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise InputFileError(path, missing) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise InputFileError(path, f"cannot be read: {exc}") from None
        return text, path.stem, str(path)
    shipped = shipped_plans(package)
    if name_or_path not in shipped:
        raise ConfigError(
            f"unknown {kind} {name_or_path!r}; give a .toml file or one of: {', '.join(shipped)}"
        )
    text = resources.files(package).joinpath(f"{name_or_path}.toml").read_text(encoding="utf-8")
    return text, name_or_path, f"built-in {kind} {name_or_path}"
