"""rosbags type store with the loco_msgs types registered from their ``.msg`` files.

The ``.msg`` files in ``src/loco_msgs/msg`` are the single source of the interface: the
CMake build generates the rclpy classes from them and this module registers the same text
with rosbags, so bags can be written and read without ROS.
"""

from __future__ import annotations

import os
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

PACKAGE = "loco_msgs"
#: Environment variable naming a directory of ``.msg`` files that overrides the search.
MSG_DIR_ENV = "LOCO_MSGS_MSG_DIR"
#: The source tree's message directory, when running from a checkout.
_SOURCE_MSG_DIR = Path(__file__).resolve().parents[2] / PACKAGE / "msg"


class MsgDirNotFoundError(FileNotFoundError):
    """No directory with the loco_msgs ``.msg`` files was found."""


def msg_dir() -> Path:
    """The directory holding the loco_msgs ``.msg`` files.

    Searched in order: ``$LOCO_MSGS_MSG_DIR``; ``<prefix>/share/loco_msgs/msg`` for each
    prefix on ``AMENT_PREFIX_PATH`` (what rclpy uses); the source tree.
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


def msg_type_names(directory: Path | None = None) -> tuple[str, ...]:
    """Full type names (``loco_msgs/msg/Name``) of every ``.msg`` file, sorted."""
    directory = msg_dir() if directory is None else directory
    return tuple(f"{PACKAGE}/msg/{path.stem}" for path in sorted(directory.glob("*.msg")))


def typestore(directory: Path | None = None) -> Typestore:
    """A ROS 2 Jazzy type store with every loco_msgs message registered."""
    directory = msg_dir() if directory is None else directory
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(directory.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{PACKAGE}/msg/{path.stem}"))
    store.register(types)
    return store
