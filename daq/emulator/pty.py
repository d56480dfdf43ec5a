"""The emulated limb on a pseudo-terminal: a real serial device path the host can open.

The emulator owns the pty's master side and keeps the slave side open too, so a host
closing its port (between trials) is not an error here; the next ``daq run`` connects
afresh with HELLO. Both sides are raw (no echo, no line editing, no Ctrl-C byte turned into
a signal), as a USB CDC ACM port is.

The optional ``link`` is a symlink to the pty, a stable name for ``--port``. While an
emulator runs it holds a claim on that path (on Linux, an abstract-namespace socket named
after it, which the kernel releases however the process ends), so a second emulator asked
for the same path is refused instead of taking it over; a link left behind by an emulator
that was killed is replaced. On exit the emulator removes the link only if it still points
to its own pty, and switches the firmware's PWM off (:meth:`LimbFirmware.power_off`).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import select
import socket
import sys
import threading
import time
import tty
from pathlib import Path
from types import TracebackType

from daq.core.errors import LinkPathInUseError
from daq.emulator.firmware import LimbFirmware

STEP_S = 0.001
"""Longest wait between two looks at the port and the limb."""


class PtyEmulator:
    """Runs a :class:`LimbFirmware` behind a pty, in the foreground or on a thread."""

    def __init__(self, firmware: LimbFirmware, *, link: Path | None = None) -> None:
        self.firmware = firmware
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.link = link
        self._claim: socket.socket | None = None
        if link is not None:
            try:
                self._claim = _claim(link)
                if link.is_symlink():
                    link.unlink()  # a stale link from an emulator that died; never a file
                link.symlink_to(self.path)
            except BaseException:
                self._release()
                self._close_all()
                raise
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._boot = time.monotonic()
        self._cut_requested = False
        self._fds_closed = threading.Event()
        self.switched_off_at_exit = False
        """The coils were still driven when the emulator stopped, and it switched them off."""
        self.tx_overflow = 0
        """Frames dropped because nobody read the port and its buffer was full."""

    def now(self) -> float:
        return time.monotonic() - self._boot

    def run(self) -> None:
        """Serve until :meth:`stop` (from another thread or a signal handler)."""
        try:
            self._serve()
        finally:
            self.power_off()

    def power_off(self) -> bool:
        """PWM off, as the firmware does on every exit path; True if it was on."""
        was_on = self.firmware.power_off(self.now())
        self.switched_off_at_exit |= was_on
        return was_on

    def _serve(self) -> None:
        firmware = self.firmware
        while not self._stop.is_set():
            if self._cut_requested:
                self._close_fds()
                firmware.advance_time(self.now())  # the limb lives on: its watchdog acts
                self._stop.wait(STEP_S)
                continue
            try:
                ready, _, _ = select.select([self._master], [], [], STEP_S)
            except (OSError, ValueError):
                break
            if ready:
                data = self._read()
                if data:
                    firmware.receive(data, self.now())
            for chunk in firmware.advance(self.now()):
                self._write(chunk)

    def _read(self) -> bytes:
        try:
            return os.read(self._master, 4096)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # nothing on the slave side: not an error here
                return b""
            raise

    def _write(self, chunk: bytes) -> None:
        try:
            written = os.write(self._master, chunk)
        except BlockingIOError:
            self.tx_overflow += 1
            return
        except OSError:
            self.tx_overflow += 1
            return
        if written < len(chunk):
            self.tx_overflow += 1

    def start(self) -> PtyEmulator:
        self._thread = threading.Thread(target=self.run, name="pty-emulator", daemon=True)
        self._thread.start()
        return self

    def cut(self) -> None:
        """Pull the cable: the host's port fails, the limb keeps running (watchdog and all)."""
        self._cut_requested = True
        if self._thread is not None and self._thread.is_alive():
            self._fds_closed.wait(timeout=5)  # the serving thread closes them between polls
        else:
            self._close_fds()

    def _close_all(self) -> None:
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _close_fds(self) -> None:
        if self._fds_closed.is_set():
            return
        self._close_all()
        self._fds_closed.set()

    def stop_soon(self) -> None:
        """Ask :meth:`run` to return (safe from a signal handler)."""
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self.power_off()
        self._close_fds()
        if self.link is not None:
            with contextlib.suppress(OSError):
                if self.link.is_symlink() and os.readlink(self.link) == self.path:
                    self.link.unlink()
        self._release()

    def _release(self) -> None:
        claim, self._claim = self._claim, None
        if claim is not None:
            claim.close()

    def __enter__(self) -> PtyEmulator:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def _claim(link: Path) -> socket.socket | None:
    """Hold ``link`` for this process, or raise :class:`LinkPathInUseError` if another has it.

    Linux only (abstract sockets); elsewhere no claim is made and the last emulator wins.
    """
    if not sys.platform.startswith("linux"):
        return None
    absolute = Path(os.path.abspath(link.parent)) / link.name
    digest = hashlib.sha256(os.fsencode(absolute)).hexdigest()[:40]
    claim = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        claim.bind(f"\0daq-emulate-link-{digest}")
    except OSError as exc:
        claim.close()
        if exc.errno != errno.EADDRINUSE:
            raise
        target = os.readlink(link) if link.is_symlink() else "a pseudo-terminal"
        raise LinkPathInUseError(link, target) from None
    return claim
