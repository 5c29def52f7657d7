"""rosbags type store with the loco_msgs types registered from their `.msg` files.

The CMake build generates the rclpy classes from `src/loco_msgs/msg`; this module registers
the same text with rosbags (`loco_core.msgdefs` finds it), so bags are written and read,
and messages serialised to CDR, without the ROS runtime.

Two stores:
- `typestore()`: a new full ROS 2 Jazzy store plus loco_msgs (the bag writer and reader). Building it
  costs a process about 0.2 s (rosbags' Python module of every ROS 2 type, and parsing the `.msg` files).
- `shared_typestore()`: one per process, for the per-sample conversions (loco_bag.cdr, cdr_columns): only
  the project's types (`project_type_names` and every type their fields use), registered into an empty
  store from their definitions, which the first full build writes to a cache file keyed by rosbags'
  installed definitions and the `.msg` files (about 0.05 s). The same definitions give the same classes and CDR; a
  type outside them is served by `store_for` from the full store.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any, Iterator

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from loco_core.msgdefs import msg_files

_NAME, _ARRAY, _SEQUENCE = 2, 3, 4  # rosbags' Nodetype values (rosbags.typesys.base.Nodetype)
_EXTRA_TYPES = ("std_msgs/msg/String", "rosgraph_msgs/msg/Clock", "diagnostic_msgs/msg/DiagnosticArray")
"""Types the project's topics use besides the table's (the scenario, /clock, the bridge's diagnostics)."""


def msg_type_names(directory: Path | None = None) -> tuple[str, ...]:
    """Full type names (`loco_msgs/msg/Name`) of every `.msg` file, sorted."""
    return tuple(msg_files(directory))


def project_type_names() -> tuple[str, ...]:
    """The types of the topic table (loco_core.topics), of every loco_msgs file, and _EXTRA_TYPES, sorted."""
    from loco_core.topics import TOPIC_TYPES

    return tuple(sorted({*TOPIC_TYPES.values(), *msg_type_names(), *_EXTRA_TYPES}))


def typestore(directory: Path | None = None) -> Typestore:
    """A new ROS 2 Jazzy type store with every loco_msgs message registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, path in msg_files(directory).items():
        types.update(get_types_from_msg(path.read_text(), name))
    store.register(types)
    return store


@functools.cache
def full_typestore() -> Typestore:
    """One full store per process (typestore()), built when a type outside the project's is asked for."""
    return typestore()


@functools.cache
def shared_typestore() -> Typestore:
    """One type store per process, for the per-sample CDR conversions: the project's types (module docstring)."""
    definitions = _cached_definitions()
    store = get_typestore(Stores.EMPTY)
    store.register(definitions)
    return store


def store_for(type_name: str) -> Typestore:
    """shared_typestore() when it knows `type_name`, else the full store."""
    store = shared_typestore()
    return store if type_name in store.fielddefs else full_typestore()


def _referenced(descriptor: tuple[Any, Any]) -> Iterator[str]:
    kind, detail = descriptor
    if kind == _NAME:
        yield detail
    elif kind in (_ARRAY, _SEQUENCE):
        yield from _referenced(detail[0])


def project_definitions(store: Typestore) -> dict[str, Any]:
    """The definitions (rosbags fielddefs) of the project's types and of every type their fields use."""
    wanted: dict[str, Any] = {}
    pending = list(project_type_names())
    while pending:
        name = pending.pop()
        if name in wanted:
            continue
        wanted[name] = store.fielddefs[name]
        for _, descriptor in wanted[name][1]:
            pending.extend(_referenced(descriptor))
    return wanted


def _cache_file() -> Path:
    import rosbags.typesys

    jazzy = Path(rosbags.typesys.__file__).parent / "stores" / "ros2_jazzy.py"  # rosbags' definitions: its install
    stat = jazzy.stat()
    digest = hashlib.sha256(f"{jazzy}:{stat.st_size}:{stat.st_mtime_ns}".encode())
    for name, path in msg_files().items():
        digest.update(name.encode())
        digest.update(path.read_bytes())
    digest.update(repr(project_type_names()).encode())
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return root / "loco" / "typestore" / f"{digest.hexdigest()[:24]}.pickle"


def _cached_definitions() -> dict[str, Any]:
    """The project's definitions from the cache file, or from a full store (then written, atomically: processes
    of a graph start at once; a failure only costs the next process the full build)."""
    path = _cache_file()
    try:
        definitions: dict[str, Any] = pickle.loads(path.read_bytes())
        return definitions
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ValueError):
        pass
    definitions = project_definitions(full_typestore())
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".pickle", delete=False) as handle:
            handle.write(pickle.dumps(definitions))
        os.replace(handle.name, path)
    except OSError:
        pass
    return definitions
