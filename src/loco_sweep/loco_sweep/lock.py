"""One driver per sweep directory: an exclusive flock on DIR/.lock, held for the driver's life.

The kernel drops the lock when its file descriptor closes, on every exit (return, exception,
Ctrl-C, SIGKILL), so a dead driver never leaves the directory locked. The file stays (an
unlinked lock file would let two drivers each lock a file of their own); it holds the
holder's pid and host, for the second driver's error message.
"""

from __future__ import annotations

import fcntl
import os
import socket
from pathlib import Path

from loco_core.errors import LocoError

LOCK = ".lock"


class DirectoryLocked(LocoError):
    """Another driver holds the sweep directory."""


class DirectoryLock:
    """`with DirectoryLock(out):` the directory is this process's until the block ends."""

    def __init__(self, directory: Path | str):
        self.directory = Path(directory)
        self.path = self.directory / LOCK
        self._fd: int | None = None

    def acquire(self) -> None:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise DirectoryLocked(
                f"{self.directory}: another loco sweep is running in this directory{holder}; "
                f"wait for it to end, or choose another --out"
            ) from None
        except OSError as error:
            os.close(fd)
            raise DirectoryLocked(f"{self.path}: cannot lock the sweep directory: {error.strerror}") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
            except OSError:
                pass
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None

    @property
    def holder(self) -> str:
        """What the lock file says of its holder ("pid N on HOST"), or ""."""
        try:
            return self.path.read_text().strip()
        except OSError:
            return ""

    def __enter__(self) -> "DirectoryLock":
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _read_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 200, 0).decode(errors="replace").strip()
    except OSError:
        return ""
    return f" ({text})" if text else ""
