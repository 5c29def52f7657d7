"""Many CDR messages of one topic at once, as rows of a numpy structured array.

A per-sample topic's messages all have the same layout: the strings (frame ids, joint names)
and sequence lengths are the same in every message, so every field sits at the same offset.
`RecordLayout.of(msg)` takes those from one message and lays out the rest from the type's
definition (loco_bag.cdr_codegen's field walk, the same alignment rules): a numpy dtype whose
fields are the message's primitives and arrays, named by their dotted path
("header.stamp.sec", "twist.covariance"). Then `encode` turns columns into the bytes of n
messages with one `tobytes()`, and `decode` reads n messages with one `np.frombuffer`; both
are byte for byte what the per-message serialiser writes and reads (test/msgs/test_cdr_columns.py
checks them against rosbags). A message whose strings or sequence lengths differ from the
layout's (`matches` is False for it) is left to the per-message decoder.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from loco_bag.cdr_codegen import PRIMITIVES, _leaves
from loco_bag.typestore import shared_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

HEADER = "cdr_header"
"""The 4-byte encapsulation header (little-endian CDR) at the start of every record."""
LITTLE_ENDIAN = np.frombuffer(b"\x00\x01\x00\x00", dtype="V4")[0]


def _value(msg: Any, path: str) -> Any:
    for name in path.split(".")[1:]:
        msg = getattr(msg, name)
    return msg


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) // size * size


@dataclass(frozen=True)
class RecordLayout:
    """The fixed layout of one topic's messages: dtype, which fields vary, and the constant bytes."""

    type_name: str
    dtype: np.dtype
    fields: tuple[str, ...]
    """The primitive and array fields (dotted paths without the leading "m."), in wire order."""
    constant: np.ndarray
    """One record (structured scalar array of shape (1,)) holding the strings and sequence counts."""
    constant_fields: tuple[str, ...]

    @classmethod
    def of(cls, msg: Any, type_name: str | None = None, store: Typestore | None = None) -> "RecordLayout":
        """The layout of messages shaped like `msg` (a rosbags message: same strings and sequence lengths)."""
        store = store or shared_typestore()
        type_name = type_name or msg.__msgtype__
        names: list[str] = [HEADER]
        formats: list[Any] = ["V4"]
        offsets = [0]
        fields: list[str] = []
        constant_fields = [HEADER]
        pos = 0

        def add(name: str, fmt: Any, at: int, varying: bool) -> None:
            end = offsets[-1] + np.dtype(formats[-1]).itemsize
            if 4 + at > end:  # alignment padding as a field of its own: copies keep its zeros
                names.append(f"#pad{len(names)}")
                formats.append(f"V{4 + at - end}")
                offsets.append(end)
                constant_fields.append(names[-1])
            names.append(name)
            formats.append(fmt)
            offsets.append(4 + at)
            (fields if varying else constant_fields).append(name)

        def add_string(name: str, text: str, at: int) -> int:
            data = text.encode() + b"\x00"
            add(name + "#len", "<u4", at, False)
            add(name + "#text", f"V{len(data)}", at + 4, False)
            return at + 4 + len(data)

        for kind, path, detail in _leaves(store, type_name, "m"):
            name = path[2:]
            if kind in ("begin", "end"):
                continue
            if kind == "prim":
                _, size, dtype = PRIMITIVES[detail]
                pos = _align(pos, size)
                add(name, dtype, pos, True)
                pos += size
            elif kind == "string":
                pos = add_string(name, _value(msg, path), _align(pos, 4))
            elif kind in ("array", "sequence"):
                base, length = detail
                _, size, dtype = PRIMITIVES[base]
                count = length if kind == "array" else len(_value(msg, path))
                if kind == "sequence":
                    pos = _align(pos, 4)
                    add(name + "#count", "<u4", pos, False)
                    pos += 4
                if count:
                    pos = _align(pos, size)
                    add(name, (dtype, (count,)), pos, True)
                    pos += size * count
            else:  # arrays and sequences of strings
                strings = list(_value(msg, path))
                pos = _align(pos, 4)
                if kind == "sequence_string":
                    add(name + "#count", "<u4", pos, False)
                    pos += 4
                for i, text in enumerate(strings):
                    pos = add_string(f"{name}#{i}", text, _align(pos, 4))
        layout = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": 4 + pos})
        from loco_bag.cdr import to_cdr

        data = to_cdr(msg)
        if len(data) != layout.itemsize:
            raise ValueError(f"{type_name}: layout of {layout.itemsize} bytes for a {len(data)}-byte message")
        constant = np.frombuffer(data, dtype=layout).copy()
        return cls(type_name, layout, tuple(fields), constant, tuple(constant_fields))

    @property
    def size(self) -> int:
        return self.dtype.itemsize

    def encode(self, n: int, columns: Mapping[str, Any]) -> np.ndarray:
        """n records: the constant fields from the layout, the named fields from `columns`
        (arrays of n rows, or scalars for every row); fields not named stay as in the layout's message."""
        records = np.repeat(self.constant, n)
        for name, values in columns.items():
            records[name] = values
        return records

    def decode(self, data: bytes | memoryview | np.ndarray, n: int | None = None) -> np.ndarray:
        """The records of `data` (n back-to-back messages of this layout), read in place."""
        return np.frombuffer(data, dtype=self.dtype, count=-1 if n is None else n)

    def matches(self, records: np.ndarray) -> np.ndarray:
        """Per record: little-endian CDR with this layout's strings and sequence lengths."""
        ok = np.ones(records.shape, dtype=bool)
        for name in self.constant_fields:
            ok &= records[name] == self.constant[name][0]
        return ok


def stamps_ns(records: np.ndarray, prefix: str = "header.stamp") -> np.ndarray:
    """Header stamps (int64 ns) of records that start with a std_msgs/Header."""
    stamps: np.ndarray = records[f"{prefix}.sec"].astype(np.int64) * 1_000_000_000 + records[f"{prefix}.nanosec"]
    return stamps


def stamp_columns(stamps: np.ndarray, prefix: str = "header.stamp") -> dict[str, np.ndarray]:
    """The header.stamp.sec/nanosec columns of int64 ns stamps (as loco_core.messages.split_stamp)."""
    stamps = np.asarray(stamps, dtype=np.int64)
    return {f"{prefix}.sec": stamps // 1_000_000_000, f"{prefix}.nanosec": stamps % 1_000_000_000}
