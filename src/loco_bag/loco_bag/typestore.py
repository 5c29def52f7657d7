"""rosbags type store with the loco_msgs types registered from their `.msg` files.

The CMake build generates the rclpy classes from `src/loco_msgs/msg`; this module registers
the same text with rosbags (`loco_core.msgdefs` finds it), so bags are written and read,
and messages serialised to CDR, without the ROS runtime.
"""

from __future__ import annotations

import functools
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from loco_core.msgdefs import msg_files


def msg_type_names(directory: Path | None = None) -> tuple[str, ...]:
    """Full type names (`loco_msgs/msg/Name`) of every `.msg` file, sorted."""
    return tuple(msg_files(directory))


def typestore(directory: Path | None = None) -> Typestore:
    """A new ROS 2 Jazzy type store with every loco_msgs message registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, path in msg_files(directory).items():
        types.update(get_types_from_msg(path.read_text(), name))
    store.register(types)
    return store


@functools.cache
def shared_typestore() -> Typestore:
    """One type store per process, for the per-sample CDR conversions."""
    return typestore()
