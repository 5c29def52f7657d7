"""The loco_msgs `.msg` files, read without ROS: where they are and the constants they define.

The `.msg` files in `src/loco_msgs/msg` are the single source of the interface: rosidl
generates the rclpy classes from them, `loco_bag.typestore` registers the same text with
rosbags, and the ROS-free cores take their constants (status bits, level codes, modes,
flags) from here, so no number is written twice.
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path

PACKAGE = "loco_msgs"
MSG_DIR_ENV = "LOCO_MSGS_MSG_DIR"
"""Environment variable naming a directory of `.msg` files that overrides the search."""
_SOURCE_MSG_DIR = Path(__file__).resolve().parents[2] / PACKAGE / "msg"
_CONSTANT = re.compile(r"^\s*(u?int\d+|bool|float\d+)\s+([A-Z][A-Z0-9_]*)\s*=\s*(\S+)")


class MsgDirNotFoundError(FileNotFoundError):
    """No directory with the loco_msgs `.msg` files was found."""


def msg_dir() -> Path:
    """The directory holding the loco_msgs `.msg` files.

    Searched in order: `$LOCO_MSGS_MSG_DIR`; `<prefix>/share/loco_msgs/msg` for each prefix
    on `AMENT_PREFIX_PATH` (what rclpy uses); the source tree.
    """
    candidates: list[Path] = []
    override = os.environ.get(MSG_DIR_ENV)
    if override:
        candidates.append(Path(override))
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / PACKAGE / "msg")
    candidates.append(_SOURCE_MSG_DIR)
    for candidate in candidates:
        if any(candidate.glob("*.msg")):
            return candidate
    searched = ", ".join(str(c) for c in candidates)
    raise MsgDirNotFoundError(f"no {PACKAGE} .msg files found (searched {searched})")


def msg_files(directory: Path | None = None) -> dict[str, Path]:
    """{full type name (`loco_msgs/msg/Name`): path} of every `.msg` file, sorted by name."""
    directory = msg_dir() if directory is None else directory
    return {f"{PACKAGE}/msg/{path.stem}": path for path in sorted(directory.glob("*.msg"))}


@functools.cache
def constants(message: str) -> dict[str, int]:
    """The integer constants of one loco_msgs message, e.g. constants("TorqueCommand")["MODE_FALLBACK"]."""
    path = msg_dir() / f"{message}.msg"
    if not path.is_file():
        raise MsgDirNotFoundError(f"{path}: no such message definition")
    values: dict[str, int] = {}
    for line in path.read_text().splitlines():
        match = _CONSTANT.match(line.split("#", 1)[0])
        if match:
            values[match.group(2)] = int(match.group(3), 0)
    return values
