"""Straight-line CDR encoders and decoders generated from a message type's definition.

The per-sample topics cost each node a CDR encode or decode per message and period; rosbags'
general serialiser walks nested message definitions through the type store for every
message. Here each type's fields are flattened once (nested messages expanded) into runs of
fixed-size primitives, which one `struct` call packs or unpacks, with the strings, arrays and
sequences between them; the generated function builds the same rosbags message classes.
The definitions are rosbags' (the .msg files and the ROS 2 Jazzy type store), so nothing about
a layout is written here. Little-endian CDR (ROS 2's encapsulation 0x0001); alignment relative
to the payload after the 4-byte encapsulation header, as in Fast CDR.

Decoding reads what the type needs and ignores bytes after it, as Fast CDR does: rclpy's
serialiser sizes its buffer with the alignment of empty float64 sequences counted, which leaves
trailing bytes after such a message (rosbags rejects those).

`codec(store, type_name)` returns (encode, decode) or None for a type with a construct this
generator does not handle (bounded strings, sequences of messages, ...): loco_bag.cdr then
uses rosbags for it.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING, Any, Callable, Iterator

import numpy as np

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

Leaf = tuple[Any, ...]
"""(kind, path, detail) of one field in wire order."""

# rosbags' Nodetype values (rosbags.typesys.base.Nodetype): BASE, NAME, ARRAY, SEQUENCE
BASE, NAME, ARRAY, SEQUENCE = 1, 2, 3, 4

PRIMITIVES = {  # the type's (struct code, size = alignment, numpy dtype)
    "bool": ("?", 1, "?"),
    "byte": ("B", 1, "u1"),
    "char": ("B", 1, "u1"),
    "octet": ("B", 1, "u1"),
    "int8": ("b", 1, "i1"),
    "uint8": ("B", 1, "u1"),
    "int16": ("h", 2, "<i2"),
    "uint16": ("H", 2, "<u2"),
    "int32": ("i", 4, "<i4"),
    "uint32": ("I", 4, "<u4"),
    "int64": ("q", 8, "<i8"),
    "uint64": ("Q", 8, "<u8"),
    "float32": ("f", 4, "<f4"),
    "float64": ("d", 8, "<f8"),
}


class Unsupported(Exception):
    """A construct the generator leaves to rosbags."""


def _leaves(store: Typestore, type_name: str, path: str) -> list[Leaf]:
    """The type's fields in wire order, nested messages expanded: (kind, path, detail)."""
    out: list[Leaf] = []
    fielddefs: list[tuple[str, tuple[int, Any]]] = list(store.fielddefs[type_name][1])
    for name, (node, desc) in fielddefs:
        field = f"{path}.{name}"
        if node == NAME:
            out.append(("begin", field, desc))
            out += _leaves(store, desc, field)
            out.append(("end", field, desc))
        elif node == BASE:
            base, bound = desc
            if base == "string" and not bound:
                out.append(("string", field, None))
            elif base in PRIMITIVES:
                out.append(("prim", field, base))
            else:
                raise Unsupported(f"{type_name}.{name}: {base}")
        elif node in (ARRAY, SEQUENCE):
            (sub_node, sub_desc), length = desc
            if sub_node != BASE or sub_desc[0] not in PRIMITIVES and sub_desc[0] != "string":
                raise Unsupported(f"{type_name}.{name}: array of {sub_desc}")
            if node == SEQUENCE and length:
                raise Unsupported(f"{type_name}.{name}: bounded sequence")
            kind = "array" if node == ARRAY else "sequence"
            out.append(
                (
                    kind + ("_string" if sub_desc[0] == "string" else ""),
                    field,
                    (sub_desc[0], length if node == ARRAY else None),
                )
            )
        else:
            raise Unsupported(f"{type_name}.{name}: node {node}")
    return out


class _Source:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.indent = 1

    def add(self, line: str) -> None:
        self.lines.append("    " * self.indent + line)


def _runs(leaves: list[Leaf]) -> Iterator[Leaf]:
    """Group consecutive primitives into runs; other leaves pass through."""
    run: list[Leaf] = []
    for leaf in leaves:
        if leaf[0] == "prim":
            run.append(leaf)
            continue
        if run:
            yield ("run", run)
            run = []
        yield leaf
    if run:
        yield ("run", run)


def _run_format(run: list[Leaf], known: int) -> tuple[str, int]:
    """(struct format with pad bytes, known alignment after) of a run that starts aligned to its
    first element; the caller aligns pos there first."""
    first = PRIMITIVES[run[0][2]][1]
    offset, fmt = 0, "<"
    align = max(known, first)
    for _, _, base in run:
        code, size, _ = PRIMITIVES[base]
        if size > align:
            raise Unsupported("run needs more alignment than known")
        pad = (-offset) % size
        fmt += "x" * pad + code
        offset += pad + size
    # after the run, pos is known modulo the largest power of two dividing (start alignment, offset)
    after = align
    while after > 1 and offset % after:
        after //= 2
    return fmt, after


def _split_runs(run: list[Leaf], known: int) -> list[list[Leaf]]:
    """Split a run where an element needs more alignment than its start guarantees."""
    pieces: list[list[Leaf]] = []
    current: list[Leaf] = []
    align = known
    for leaf in run:
        size = PRIMITIVES[leaf[2]][1]
        if current and size > max(align, PRIMITIVES[current[0][2]][1]):
            pieces.append(current)
            current = []
        current.append(leaf)
    if current:
        pieces.append(current)
    return pieces


def _encoder(store: Typestore, type_name: str) -> Callable[[Any], bytes]:
    leaves = _leaves(store, type_name, "m")
    src = _Source()
    src.add("out = [b'\\x00\\x01\\x00\\x00']")
    src.add("pos = 0")
    known = 8
    for item in _runs(leaves):
        kind = item[0]
        if kind in ("begin", "end"):
            continue
        if kind == "run":
            for piece in _split_runs(item[1], known):
                first = PRIMITIVES[piece[0][2]][1]
                if first > known:
                    _pad_code(src, first)
                    known = first
                fmt, after = _run_format(piece, known)
                size = struct.calcsize(fmt)
                values = ", ".join(path for _, path, _ in piece)
                src.add(f"out.append(pack({fmt!r}, {values}))")
                src.add(f"pos += {size}")
                known = after
        elif kind == "string":
            if known < 4:
                _pad_code(src, 4)
            src.add(f"s = string_bytes({item[1]})")
            src.add("out.append(s); pos += len(s)")
            known = 1
        elif kind in ("array", "sequence"):
            base, length = item[2]
            code, size, dtype = PRIMITIVES[base]
            if kind == "sequence":
                if known < 4:
                    _pad_code(src, 4)
                src.add(f"a = asarray({item[1]}, dtype={dtype!r})")
                src.add("out.append(pack('<I', a.size)); pos += 4")
                known = 4
            else:
                src.add(f"a = asarray({item[1]}, dtype={dtype!r})")
                src.add(f"if a.size != {length}: raise ValueError('{item[1][2:]}: expected {length} values')")
            if size > known:
                src.add(f"if a.size: pad = (-pos) % {size}; out.append(bytes(pad)); pos += pad")
            src.add("b = a.tobytes(); out.append(b); pos += len(b)")
            known = 1 if kind == "sequence" else _known_after(known, size, length)
        elif kind in ("array_string", "sequence_string"):
            base, length = item[2]
            if known < 4:
                _pad_code(src, 4)
            if kind == "sequence_string":
                src.add(f"strings = {item[1]}")
                src.add("out.append(pack('<I', len(strings))); pos += 4")
            else:
                src.add(f"strings = {item[1]}")
                src.add(f"if len(strings) != {length}: raise ValueError('{item[1][2:]}: expected {length} strings')")
            src.add("for t in strings:")
            src.add("    pad = (-pos) % 4; s = string_bytes(t)")
            src.add("    out.append(bytes(pad)); out.append(s); pos += pad + len(s)")
            known = 1
    src.add("return b''.join(out)")
    code = "def encode(m):\n" + "\n".join(src.lines) + "\n"
    namespace: dict[str, Any] = {"pack": struct.pack, "asarray": np.asarray, "string_bytes": _string_bytes}
    exec(compile(code, f"<cdr encode {type_name}>", "exec"), namespace)
    encode: Callable[[Any], bytes] = namespace["encode"]
    return encode


def _known_after(known: int, size: int, count: int) -> int:
    offset = size * count
    after = max(known, size)
    while after > 1 and offset % after:
        after //= 2
    return after


def _pad_code(src: _Source, size: int) -> None:
    src.add(f"pad = (-pos) % {size}")
    src.add("if pad: out.append(bytes(pad)); pos += pad")


def _string_bytes(text: str) -> bytes:
    """A CDR string: uint32 length with the NUL, the UTF-8 bytes, the NUL (aligned by the caller)."""
    data = text.encode()
    return struct.pack("<I", len(data) + 1) + data + b"\x00"


def _read_string(buf: memoryview, pos: int) -> tuple[str, int]:
    """The CDR string at pos (aligned by the caller) and the position after it."""
    (length,) = struct.unpack_from("<I", buf, pos)
    if length < 1 or buf[pos + 3 + length] != 0:
        raise ValueError("bad CDR string")
    return bytes(buf[pos + 4 : pos + 3 + length]).decode(), pos + 4 + length


def _decoder(store: Typestore, type_name: str) -> Callable[[bytes], Any]:
    leaves = _leaves(store, type_name, "m")
    src = _Source()
    src.add("if len(data) < 4 or data[0] != 0 or data[1] != 1: raise ValueError('not little-endian CDR')")
    src.add("buf = memoryview(data)[4:]")
    if any(kind in ("array", "sequence") and detail[0] == "float64" for kind, _, detail in leaves):
        src.add("f8 = frombuffer(buf, dtype='<f8', count=len(buf) >> 3)")
    src.add("pos = 0")
    known = 8
    stack: list[list[tuple[str, str]]] = [[]]  # per open message: (field name, expression)
    counter = [0]

    def var() -> str:
        counter[0] += 1
        return f"v{counter[0]}"

    for item in _runs(leaves):
        kind = item[0]
        if kind == "begin":
            stack.append([])
            continue
        if kind == "end":
            fields = stack.pop()
            name = var()
            args = ", ".join(f"{f}={e}" for f, e in fields)
            cls = f"T_{item[2].replace('/', '_')}"
            src.add(f"{name} = {cls}({args})")
            stack[-1].append((item[1].rsplit(".", 1)[1], name))
            continue
        if kind == "run":
            for piece in _split_runs(item[1], known):
                first = PRIMITIVES[piece[0][2]][1]
                if first > known:
                    src.add(f"pos = (pos + {first - 1}) & {~(first - 1)}")
                    known = first
                fmt, after = _run_format(piece, known)
                names = [var() for _ in piece]
                src.add(f"{', '.join(names)}, = unpack_from({fmt!r}, buf, pos)")
                src.add(f"pos += {struct.calcsize(fmt)}")
                for (_, path, _), n in zip(piece, names):
                    stack[-1].append((path.rsplit(".", 1)[1], n))
                known = after
        elif kind == "string":
            if known < 4:
                src.add("pos = (pos + 3) & ~3")
            n = var()
            src.add(f"{n}, pos = read_string(buf, pos)")
            stack[-1].append((item[1].rsplit(".", 1)[1], n))
            known = 1
        elif kind in ("array", "sequence"):
            base, length = item[2]
            _, size, dtype = PRIMITIVES[base]
            n = var()
            if kind == "sequence":
                if known < 4:
                    src.add("pos = (pos + 3) & ~3")
                src.add("count, = unpack_from('<I', buf, pos)")
                src.add("pos += 4")
                count = "count"
                known = 4
            else:
                count = str(length)
            if size > known:
                guard = f"if {count}: " if kind == "sequence" else ""  # an empty sequence is not aligned
                src.add(f"{guard}pos = (pos + {size - 1}) & {~(size - 1)}")
            if dtype == "<f8":  # a slice of one float64 view of the payload: cheaper than a frombuffer each
                src.add(f"{n} = f8[pos >> 3:(pos >> 3) + {count}]")
            else:
                src.add(f"{n} = frombuffer(buf, dtype={dtype!r}, count={count}, offset=pos)")
            src.add(f"pos += {size} * {count}")
            stack[-1].append((item[1].rsplit(".", 1)[1], n))
            known = 1 if kind == "sequence" else _known_after(known, size, length)
        elif kind in ("array_string", "sequence_string"):
            base, length = item[2]
            n = var()
            if known < 4:
                src.add("pos = (pos + 3) & ~3")
            if kind == "sequence_string":
                src.add("count, = unpack_from('<I', buf, pos)")
                src.add("pos += 4")
                count = "count"
            else:
                count = str(length)
            src.add(f"{n} = []")
            src.add(f"for _ in range({count}):")
            src.add("    text, pos = read_string(buf, (pos + 3) & ~3)")
            src.add(f"    {n}.append(text)")
            stack[-1].append((item[1].rsplit(".", 1)[1], n))
            known = 1
    src.add("if pos > len(buf): raise ValueError('truncated CDR message')")  # an array slice past the end
    args = ", ".join(f"{f}={e}" for f, e in stack[0])
    src.add(f"return T_root({args})")
    code = "def decode(data):\n" + "\n".join(src.lines) + "\n"
    namespace: dict[str, Any] = {
        "unpack_from": struct.unpack_from,
        "frombuffer": np.frombuffer,
        "read_string": _read_string,
        "T_root": store.types[type_name],
    }
    for kind, _, desc in leaves:
        if kind == "begin":
            namespace[f"T_{desc.replace('/', '_')}"] = store.types[desc]
    exec(compile(code, f"<cdr decode {type_name}>", "exec"), namespace)
    decode: Callable[[bytes], Any] = namespace["decode"]
    return decode


def codec(store: Typestore, type_name: str) -> tuple[Callable[[Any], bytes], Callable[[bytes], Any]] | None:
    """(encode(msg) -> CDR bytes, decode(CDR bytes) -> msg) for the type, or None (use rosbags)."""
    try:
        return _encoder(store, type_name), _decoder(store, type_name)
    except Unsupported:
        return None
