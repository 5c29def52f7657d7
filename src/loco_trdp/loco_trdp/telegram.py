"""TRDP-format process-data (PD) telegram framing: the 40-byte header, its FCS, the padded dataset.

One telegram = one UDP datagram: a 40-byte PD header (IEC 61375-2-3 layout, as the
TCNopen TRDP stack sends it) and a dataset zero-padded to a multiple of 4. This is
TRDP-format data, not a TCN stack (no ECN addressing, multicast, topology counters or
SDT); docs/pcc-link.md gives the link byte by byte.

Everything is big-endian except the header FCS, which is stored little-endian.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Iterable

# ------------------------------------------------------------------ header
PD_UDP_PORT = 17224
PROTOCOL_VERSION = 0x0100
PROTOCOL_VERSION_MAJOR_MASK = 0xFF00  # as TCNopen: only the major byte must match
MSG_PD = 0x5064  # 'Pd' process data
MSG_PR = 0x5072  # 'Pr' pull request
MSG_PP = 0x5070  # 'Pp' pull reply
MSG_PE = 0x5065  # 'Pe' error
MSG_TYPES = (MSG_PD, MSG_PR, MSG_PP, MSG_PE)
HEADER_SIZE = 40
MAX_DATASET_LENGTH = 1432  # 1500-byte Ethernet MTU - 20 IP - 8 UDP - 40 header
SEQUENCE_MODULUS = 1 << 32
DEFAULT_TIMEOUT_NS = 100_000_000  # TRDP's default PD subscriber timeout, 100 ms

_HEADER = struct.Struct(">IHHIIIIIII")  # bytes 0-35, covered by the FCS
_FCS = struct.Struct("<I")  # bytes 36-39


class CodecError(ValueError):
    """A telegram or dataset cannot be encoded or decoded."""


class FcsError(CodecError):
    """The header FCS does not match the CRC-32 of header bytes 0-35."""


class FormatError(CodecError):
    """Too short, wrong protocol version or msgType, or a length that does not fit."""


class ComIdError(CodecError):
    """A well-formed telegram of another comId than the one expected."""


@dataclass(frozen=True, slots=True)
class PdHeader:
    """The PD header fields in wire order; header_fcs is the (verified) stored FCS."""

    sequence_counter: int
    protocol_version: int
    msg_type: int
    com_id: int
    etb_topo_cnt: int
    op_trn_topo_cnt: int
    dataset_length: int
    reserved: int
    reply_com_id: int
    reply_ip_address: int
    header_fcs: int


def padded_length(dataset_length: int) -> int:
    """Bytes the dataset takes on the wire: its length rounded up to a multiple of 4."""
    return (dataset_length + 3) & ~3


def header_fcs(header_bytes: bytes) -> int:
    """CRC-32 (IEEE 802.3, as zlib.crc32) of the first 36 header bytes."""
    return zlib.crc32(header_bytes[:36])


def encode_telegram(
    dataset: bytes,
    *,
    sequence_counter: int,
    com_id: int,
    msg_type: int = MSG_PD,
    etb_topo_cnt: int = 0,
    op_trn_topo_cnt: int = 0,
    reply_com_id: int = 0,
    reply_ip_address: int = 0,
) -> bytes:
    """One PD datagram: header (datasetLength = len(dataset)), dataset, zero padding."""
    if len(dataset) > MAX_DATASET_LENGTH:
        raise CodecError(f"dataset of {len(dataset)} bytes exceeds {MAX_DATASET_LENGTH}")
    if msg_type not in MSG_TYPES:
        raise CodecError(f"unknown msgType 0x{msg_type:04x}")
    try:
        head = _HEADER.pack(
            sequence_counter,
            PROTOCOL_VERSION,
            msg_type,
            com_id,
            etb_topo_cnt,
            op_trn_topo_cnt,
            len(dataset),
            0,
            reply_com_id,
            reply_ip_address,
        )
    except struct.error as error:
        raise CodecError(f"header field out of range: {error}") from None
    padding = bytes(padded_length(len(dataset)) - len(dataset))
    return head + _FCS.pack(zlib.crc32(head)) + bytes(dataset) + padding


def decode_telegram(
    datagram: bytes, *, com_id: int | None = None, msg_types: Iterable[int] = (MSG_PD,)
) -> tuple[PdHeader, bytes]:
    """(header, dataset without padding) of one PD datagram, or a CodecError.

    The datagram must be exactly 40 + padded datasetLength bytes: trailing bytes are a
    FormatError. The padding's content is ignored (nothing covers it, it carries nothing).
    """
    datagram = bytes(datagram)
    if len(datagram) < HEADER_SIZE:
        raise FormatError(f"datagram of {len(datagram)} bytes is shorter than the {HEADER_SIZE}-byte header")
    fields: tuple[int, int, int, int, int, int, int, int, int, int] = _HEADER.unpack_from(datagram)
    (stored_fcs,) = _FCS.unpack_from(datagram, 36)
    computed_fcs = header_fcs(datagram)
    if stored_fcs != computed_fcs:
        raise FcsError(f"header FCS 0x{stored_fcs:08x} != CRC-32 0x{computed_fcs:08x}")
    header = PdHeader(*fields, stored_fcs)
    if header.protocol_version & PROTOCOL_VERSION_MAJOR_MASK != PROTOCOL_VERSION & PROTOCOL_VERSION_MAJOR_MASK:
        raise FormatError(f"protocolVersion 0x{header.protocol_version:04x}, expected 0x{PROTOCOL_VERSION:04x}")
    if header.msg_type not in tuple(msg_types):
        raise FormatError(f"unexpected msgType 0x{header.msg_type:04x}")
    if header.dataset_length > MAX_DATASET_LENGTH:
        raise FormatError(f"datasetLength {header.dataset_length} exceeds {MAX_DATASET_LENGTH}")
    expected = HEADER_SIZE + padded_length(header.dataset_length)
    if len(datagram) != expected:
        raise FormatError(
            f"datagram of {len(datagram)} bytes, datasetLength {header.dataset_length} needs exactly {expected}"
        )
    if com_id is not None and header.com_id != com_id:
        raise ComIdError(f"comId 0x{header.com_id:08x}, expected 0x{com_id:08x}")
    return header, datagram[HEADER_SIZE : HEADER_SIZE + header.dataset_length]
