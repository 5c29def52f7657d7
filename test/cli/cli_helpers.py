"""Helpers of the command-line tests: a command on a pseudo-terminal, short scenario files."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import threading
from pathlib import Path

import yaml

from loco_core.params import CONFIG_DIR

LOCO = [sys.executable, "-m", "loco_cli.main"]
CONTROL_CHARACTERS = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")
"""Anything but tab and newline: the carriage returns and escape sequences of a redrawn line."""


def scenario_file(directory: Path, duration_s: float, name: str = "sec5_6", base: str = "sec5_6") -> Path:
    """config/scenarios/<base>.yaml cut to `duration_s` and named `name` (its seed, noise and controller kept)."""
    data = yaml.safe_load((CONFIG_DIR / "scenarios" / f"{base}.yaml").read_text())
    data.update(duration_s=duration_s, name=name)
    path = Path(directory) / f"{name}_{duration_s:g}s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


class Terminal:
    """A command with stdin, stdout and stderr on a pseudo-terminal 200 columns wide, its output collected."""

    def __init__(self, argv: list[str]):
        master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 200, 0, 0))
        self.process = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, close_fds=True)
        os.close(slave)
        self.master, self.chunks = master, []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self.master, 65536)
            except OSError:  # EIO: the command's side is closed
                return
            if not data:
                return
            self.chunks.append(data)

    def wait(self, timeout_s: float) -> tuple[int, str]:
        """(exit code, all it wrote); kills the command if it outlives the timeout."""
        try:
            code = self.process.wait(timeout_s)
        finally:
            if self.process.poll() is None:
                self.process.kill()
        self.reader.join(10.0)
        os.close(self.master)
        return code, b"".join(self.chunks).decode(errors="replace")
