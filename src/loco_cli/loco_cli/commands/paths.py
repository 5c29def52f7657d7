"""Argument types shared by the commands (the paths they write, counts): one check, one message, for every command."""

from __future__ import annotations

import argparse
from pathlib import Path


def output_directory(text: str) -> Path:
    """`--out DIR`: a directory that is or can become a directory of its own.

    Refused with argparse's one-line error (exit 2): an empty path (it would write into the
    current directory) and a path that is an existing file.
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path: name the output directory (e.g. out/run1)")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a directory")
    return path


def positive_count(text: str) -> int:
    """A whole number >= 1 (`--workers N`, `-n N`)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value
