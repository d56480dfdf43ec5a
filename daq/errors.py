"""One error tree for the whole harness.

Everything the harness raises on purpose derives from :class:`DaqError`; drivers turn
transport errors (``SerialException``, ``BleakError``, ``OSError``) into these with
``raise … from``. The CLI catches only :class:`DaqError` and prints ``str(error)`` as one
line, so every message here must make sense on its own.
"""

from __future__ import annotations

from pathlib import Path


class DaqError(Exception):
    """Root of every error the harness raises on purpose."""


class ConfigError(DaqError):
    """A setting is unknown, out of range or inconsistent."""


class InputFileError(DaqError):
    """A file given as input is missing or malformed."""

    def __init__(self, path: Path | str, problem: str, *, line: int | None = None) -> None:
        self.path = Path(path)
        self.problem = problem
        self.line = line
        where = f"{self.path}:{line}" if line is not None else str(self.path)
        super().__init__(f"{where}: {problem}")


class RecordingError(InputFileError):
    """An MCAP recording is missing, corrupt or not one of ours."""


class DriverError(DaqError):
    """The link to the limb failed."""


class DeviceNotFoundError(DriverError):
    """No limb answered at the given port, address or name."""


class LinkLostError(DriverError):
    """The link dropped during a trial."""


class ProtocolError(DriverError):
    """The limb answered, but not in a protocol version we speak."""


class SafetyError(DaqError):
    """A safety check stopped the trial: the reason is the message."""


class LinkPathInUseError(ConfigError):
    """A path asked for as a stable name of an emulator's pty belongs to a running emulator."""

    def __init__(self, path: Path | str, target: str) -> None:
        self.path = Path(path)
        self.target = target
        super().__init__(f"{self.path} is in use: another emulator serves {target} through it")
