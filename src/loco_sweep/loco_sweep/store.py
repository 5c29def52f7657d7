"""DIR/results.jsonl: one JSON line per finished case, appended with one write and synced.

A line is written with a single os.write on a file opened O_APPEND, then fsync'ed, so a
killed driver leaves at most one torn last line; `load()` drops it (and cuts it from the
file) so that a resumed sweep reruns that case.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from loco_analysis.jsonsafe import json_safe
from loco_core.errors import LocoError


class StoreError(LocoError):
    """results.jsonl cannot be read or written."""


class ResultsStore:
    """Append-only results of a sweep, keyed by case id."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self._fd: int | None = None

    def load(self) -> dict[str, dict[str, Any]]:
        """The records on disk by id (the last one wins); a torn last line is removed from the file."""
        if not self.path.exists():
            return {}
        try:
            data = self.path.read_bytes()
        except OSError as error:
            raise StoreError(f"{self.path}: cannot read: {error.strerror}") from None
        end = data.rfind(b"\n") + 1
        if end < len(data):  # a line cut by a killed driver: drop it, its case runs again
            with open(self.path, "r+b") as handle:
                handle.truncate(end)
        records: dict[str, dict[str, Any]] = {}
        for number, line in enumerate(data[:end].splitlines(), start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                raise StoreError(f"{self.path}:{number}: not a JSON line (the file was edited by hand?)") from None
            if not isinstance(record, dict) or "id" not in record:
                raise StoreError(f"{self.path}:{number}: not a case record (no id)")
            records[record["id"]] = record
        return records

    def append(self, record: dict[str, Any]) -> None:
        line = (json.dumps(json_safe(record), allow_nan=False, separators=(",", ":")) + "\n").encode()
        try:
            if self._fd is None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            view = memoryview(line)
            while view:
                written = os.write(self._fd, view)
                view = view[written:]
            os.fsync(self._fd)
        except OSError as error:
            raise StoreError(f"{self.path}: cannot write: {error.strerror}") from None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "ResultsStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
