"""One error tree for the whole harness.

Everything the harness raises on purpose derives from :class:`DaqError`; drivers turn
transport errors (``SerialException``, ``BleakError``, ``OSError``) into these with
``raise … from``. The CLI catches only :class:`DaqError`, prints ``error: str(error)`` as
one line and exits with the class's ``exit_code``, so every message here must make sense on
its own. The tree, with exit codes::

    DaqError (1)
    ├── ConfigError (1)              a setting is unknown, out of range or inconsistent
    │   ├── SettingError (1)         one setting is out of range, named as its user typed it
    │   ├── LinkPathInUseError (1)   an emulator's --link path is served by another emulator
    │   └── FolderInUseError (1)     another daq process is running a campaign in the folder
    ├── InputFileError (1)           a file given as input is missing or malformed
    │   └── RecordingError (1)       an MCAP recording is missing, corrupt or not ours
    ├── OutputError (1)              a folder or file cannot be written (full disk, a limit)
    ├── DriverError (1)              the link to the limb failed
    │   ├── DeviceNotFoundError (1)  no limb at the port, address or name
    │   ├── LinkLostError (1)        the link dropped during a trial
    │   └── ProtocolError (1)        the limb speaks another protocol version
    ├── SafetyError (1)              a safety check stopped the trial
    ├── PluginError (1)              a controller plug-in failed to load, build or step
    ├── AnalysisError (1)            a numerical analysis (the SDP solver) gave no answer
    ├── TrialEndedError (1)          a trial ran but did not complete; its recording is kept
    ├── ScheduleStoppedError (1)     a schedule stopped before its last trial
    ├── GoldenMismatchError (1)      the golden recordings changed
    ├── ReportError (1)              some recordings could not be reported
    ├── SchedulerError (1)           daq sweep: no Dask scheduler, or the local cluster failed
    ├── LiveServerError (1)          daq run --foxglove: no Foxglove SDK, or its port is taken
    └── InterruptedByUserError (130) Ctrl-C (130), SIGTERM (143) or SIGHUP (129) stopped a trial

Usage errors (an unknown option, a bad choice) are typer's and exit 2.

Every error survives a process boundary (a schedule's worker raises, the schedule reports):
:meth:`DaqError.__reduce__` pickles the message and attributes, not the constructor's
arguments, so a class with its own ``__init__`` needs nothing more.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any


class DaqError(Exception):
    """Root of every error the harness raises on purpose."""

    exit_code: int = 1

    def __reduce__(self) -> tuple[Any, ...]:
        # Exception's own reduce calls cls(*args), which fails for an __init__ of its own.
        return (_rebuilt, (type(self), self.args, self.__dict__))


def _rebuilt(cls: type[DaqError], args: tuple[Any, ...], state: dict[str, Any]) -> DaqError:
    """An error as :meth:`DaqError.__reduce__` pickled it, its ``__init__`` not called."""
    error = cls.__new__(cls, *args)
    error.args = args
    error.__dict__.update(state)
    return error


class ConfigError(DaqError):
    """A setting is unknown, out of range or inconsistent."""


class SettingError(ConfigError):
    """One setting is out of range. It carries the setting's key (``safety.input_limit``)
    and the problem (``must be a duty in (0, 1], got 2``); :meth:`worded` names the setting
    as a front end's user typed it (``daq run`` says ``--max-duty``), and ``str()`` by its
    key, as a schedule or sweep names it."""

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"{key} {problem}")

    def worded(self, name_of: Callable[[str], str]) -> str:
        return f"{name_of(self.key)} {self.problem}"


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


class PluginError(DaqError):
    """A controller plug-in failed: to import, to be a controller, to build or in a tick.
    Names the plug-in and the package (and version) that provides it."""

    def __init__(self, name: str, package: str, problem: str) -> None:
        super().__init__(f"controller plug-in {name!r} from {package}: {problem}")
        self.name = name
        self.package = package
        self.problem = problem


class AnalysisError(DaqError):
    """A numerical analysis could not answer (the SDP solver failed)."""


class TrialEndedError(DaqError):
    """The trial ran but did not complete; its recording is kept."""


class ScheduleStoppedError(DaqError):
    """A trial of the schedule did not complete, so the rest were not run."""


class GoldenMismatchError(DaqError):
    """The golden check found differences."""


class ReportError(DaqError):
    """Some of the recordings asked for could not be read (the rest were reported)."""


SIGNAL_EXIT_CODES = {"Ctrl-C": 130, "SIGTERM": 143, "SIGHUP": 129}
"""128 + the signal's number, as shells report a process a signal ended."""


class InterruptedByUserError(DaqError):
    """Ctrl-C, SIGTERM or SIGHUP stopped the trial; exits 130, 143 or 129 as shells expect."""

    exit_code = 130

    def __init__(self, by: str, message: str) -> None:
        super().__init__(message)
        self.by = by
        self.exit_code = SIGNAL_EXIT_CODES.get(by, 130)


class LinkPathInUseError(ConfigError):
    """A path asked for as a stable name of an emulator's pty belongs to a running emulator."""

    def __init__(self, path: Path | str, target: str) -> None:
        self.path = Path(path)
        self.target = target
        super().__init__(f"{self.path} is in use: another emulator serves {target} through it")


class SchedulerError(DaqError):
    """The Dask scheduler could not be reached or the local cluster did not start."""


class LiveServerError(DaqError):
    """The live Foxglove server could not start: the SDK is missing or the port is taken."""


class OutputError(DaqError):
    """A folder or file the harness writes cannot be made or written: a missing or read-only
    folder, a full disk, a file-size limit."""


class FolderInUseError(ConfigError):
    """Another daq process holds the folder's lock: it is running a campaign there."""
