"""TRDP-format process-data (PD) telegrams between the PCC and the graph; no ROS.

One telegram = one UDP datagram: a 40-byte PD header (IEC 61375-2-3 layout, as the
TCNopen TRDP stack sends it) and a dataset zero-padded to a multiple of 4. Two datasets
are defined here, one comId per layout version: the PCC's sensor frame and the graph's
torque command. docs/pcc-link.md gives the link byte by byte; this is TRDP-format data,
not a TCN stack (no ECN addressing, multicast, topology counters or SDT).

Everything is big-endian except the header FCS, which is stored little-endian.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, replace
from typing import Any, Callable, Generic, Iterable, TypeVar

import numpy as np

from loco_core.signals import NOTCH_MAX, NOTCH_MIN, Measurements, TorqueCommand

# ------------------------------------------------------------------ header
PD_UDP_PORT = 17224
PROTOCOL_VERSION = 0x0100
PROTOCOL_VERSION_MAJOR_MASK = 0xFF00     # as TCNopen: only the major byte must match
MSG_PD = 0x5064                          # 'Pd' process data
MSG_PR = 0x5072                          # 'Pr' pull request
MSG_PP = 0x5070                          # 'Pp' pull reply
MSG_PE = 0x5065                          # 'Pe' error
MSG_TYPES = (MSG_PD, MSG_PR, MSG_PP, MSG_PE)
HEADER_SIZE = 40
MAX_DATASET_LENGTH = 1432                # 1500-byte Ethernet MTU - 20 IP - 8 UDP - 40 header
SEQUENCE_MODULUS = 1 << 32
DEFAULT_TIMEOUT_NS = 100_000_000         # TRDP's default PD subscriber timeout, 100 ms

_HEADER = struct.Struct(">IHHIIIIIII")   # bytes 0-35, covered by the FCS
_FCS = struct.Struct("<I")               # bytes 36-39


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


def encode_telegram(dataset: bytes, *, sequence_counter: int, com_id: int, msg_type: int = MSG_PD,
                    etb_topo_cnt: int = 0, op_trn_topo_cnt: int = 0, reply_com_id: int = 0,
                    reply_ip_address: int = 0) -> bytes:
    """One PD datagram: header (datasetLength = len(dataset)), dataset, zero padding."""
    if len(dataset) > MAX_DATASET_LENGTH:
        raise CodecError(f"dataset of {len(dataset)} bytes exceeds {MAX_DATASET_LENGTH}")
    if msg_type not in MSG_TYPES:
        raise CodecError(f"unknown msgType 0x{msg_type:04x}")
    try:
        head = _HEADER.pack(sequence_counter, PROTOCOL_VERSION, msg_type, com_id, etb_topo_cnt,
                            op_trn_topo_cnt, len(dataset), 0, reply_com_id, reply_ip_address)
    except struct.error as error:
        raise CodecError(f"header field out of range: {error}") from None
    padding = bytes(padded_length(len(dataset)) - len(dataset))
    return head + _FCS.pack(zlib.crc32(head)) + bytes(dataset) + padding


def decode_telegram(datagram: bytes, *, com_id: int | None = None,
                    msg_types: Iterable[int] = (MSG_PD,)) -> tuple[PdHeader, bytes]:
    """(header, dataset without padding) of one PD datagram, or a CodecError.

    The datagram must be exactly 40 + padded datasetLength bytes: trailing bytes are a
    FormatError. The padding's content is ignored (nothing covers it, it carries nothing).
    """
    datagram = bytes(datagram)
    if len(datagram) < HEADER_SIZE:
        raise FormatError(f"datagram of {len(datagram)} bytes is shorter than the {HEADER_SIZE}-byte header")
    fields = _HEADER.unpack_from(datagram)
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
        raise FormatError(f"datagram of {len(datagram)} bytes, datasetLength {header.dataset_length} "
                          f"needs exactly {expected}")
    if com_id is not None and header.com_id != com_id:
        raise ComIdError(f"comId 0x{header.com_id:08x}, expected 0x{com_id:08x}")
    return header, datagram[HEADER_SIZE:HEADER_SIZE + header.dataset_length]


# ---------------------------------------------------------------- datasets
# Our own block of comIds (not registered anywhere): 0x4C4F ('LO') | dataset << 8 | layout version.
# Any change of a layout takes a new comId; a receiver never guesses a layout.
SENSOR_FRAME_COM_ID = 0x4C4F0001         # PCC -> graph, layout version 1
TORQUE_COMMAND_COM_ID = 0x4C4F0101       # graph -> PCC, layout version 1

# SensorFrame.validity bits (set = the field holds a valid sample). Axle order [11, 12, 21, 22].
VALID_MOTOR_VELOCITY = (0x0001, 0x0002, 0x0004, 0x0008)
VALID_MOTOR_TORQUE = (0x0010, 0x0020, 0x0040, 0x0080)
VALID_RADAR = 0x0100
VALID_ACCELERATION = 0x0200
VALID_PITCH = 0x0400
VALID_PITCH_RATE = 0x0800
VALID_NOTCH = 0x1000
VALID_ALL = 0x1FFF

# SensorFrame.pcc_flags bits, about the period before this sample (loco_sim.pcc.PeriodOutcome)
PCC_FALLBACK_ACTIVE = 0x0001             # fallback torque was applied (the watchdog had tripped)
PCC_COMMAND_MISSED = 0x0002              # no valid on-time command: torque held or fallback

# sample time, index; motor velocity[4], torque[4]; radar speed, radar time; acceleration, pitch,
# pitch rate; validity, pcc_flags, notch, 3 reserved bytes (sent 0, ignored)
_SENSOR_FRAME = struct.Struct(">QQ4d4ddQdddHHB3x")
# sample time, index (echoed); torque setpoint[4]; mode, 1 reserved byte, fault_flags
_TORQUE_COMMAND = struct.Struct(">QQ4dBxH")
SENSOR_FRAME_SIZE = _SENSOR_FRAME.size   # 128
TORQUE_COMMAND_SIZE = _TORQUE_COMMAND.size  # 52

Four = tuple[float, float, float, float]


def _four(values: Any, name: str) -> Four:
    values = tuple(float(v) for v in np.asarray(values, dtype=float).reshape(-1))
    if len(values) != 4:
        raise CodecError(f"{name}: expected 4 values (axles 11, 12, 21, 22), got {len(values)}")
    return values  # type: ignore[return-value]


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """PCC -> graph, one per PCC tick. Units and sign conventions as loco_core.signals.Measurements.

    A field whose validity bit is clear carries no sample (its value is whatever was sent).
    """

    sample_time_ns: int
    sample_index: int
    motor_velocity: Four              # rad/s, motor shaft
    motor_torque: Four                # N m, applied
    radar_speed: float                # m/s
    radar_time_ns: int                # sample time of the radar speed
    acceleration: float               # m/s^2 along the track, gravity removed
    pitch: float                      # rad, nose-up positive (beta + theta_V)
    pitch_rate: float                 # rad/s, nose-up positive
    validity: int                     # VALID_* bits
    pcc_flags: int = 0                # PCC_* bits
    notch: int = 0                    # 0..8, valid when VALID_NOTCH is set

    def __post_init__(self) -> None:
        object.__setattr__(self, "motor_velocity", _four(self.motor_velocity, "motor_velocity"))
        object.__setattr__(self, "motor_torque", _four(self.motor_torque, "motor_torque"))


@dataclass(frozen=True, slots=True)
class TorqueCommandFrame:
    """Graph -> PCC, one per sensor frame; echoes the sample it answers."""

    sample_time_ns: int
    sample_index: int
    torque_setpoint: Four             # N m, motor side
    mode: int = 0                     # loco_core.signals.MODE_*
    fault_flags: int = 0              # loco_core.signals.FAULT_*

    def __post_init__(self) -> None:
        object.__setattr__(self, "torque_setpoint", _four(self.torque_setpoint, "torque_setpoint"))


def _pack(layout: struct.Struct, name: str, *values: Any) -> bytes:
    try:
        return layout.pack(*values)
    except struct.error as error:
        raise CodecError(f"{name}: field out of range: {error}") from None


def _check_size(dataset: bytes, size: int, name: str) -> None:
    if len(dataset) != size:
        raise FormatError(f"{name} dataset of {len(dataset)} bytes, expected {size}")


def encode_sensor_frame(frame: SensorFrame) -> bytes:
    return _pack(_SENSOR_FRAME, "sensor frame", frame.sample_time_ns, frame.sample_index, *frame.motor_velocity,
                 *frame.motor_torque, frame.radar_speed, frame.radar_time_ns, frame.acceleration, frame.pitch,
                 frame.pitch_rate, frame.validity, frame.pcc_flags, frame.notch)


def decode_sensor_frame(dataset: bytes) -> SensorFrame:
    _check_size(dataset, SENSOR_FRAME_SIZE, "sensor frame")
    v = _SENSOR_FRAME.unpack(dataset)
    return SensorFrame(v[0], v[1], v[2:6], v[6:10], *v[10:])


def encode_torque_command(frame: TorqueCommandFrame) -> bytes:
    return _pack(_TORQUE_COMMAND, "torque command", frame.sample_time_ns, frame.sample_index,
                 *frame.torque_setpoint, frame.mode, frame.fault_flags)


def decode_torque_command(dataset: bytes) -> TorqueCommandFrame:
    _check_size(dataset, TORQUE_COMMAND_SIZE, "torque command")
    v = _TORQUE_COMMAND.unpack(dataset)
    return TorqueCommandFrame(v[0], v[1], v[2:6], *v[6:])


DATASET_DECODERS: dict[int, Callable[[bytes], Any]] = {
    SENSOR_FRAME_COM_ID: decode_sensor_frame,
    TORQUE_COMMAND_COM_ID: decode_torque_command,
}


# ------------------------------------------------- loco_core conversions
def sensor_frame_from_measurements(m: Measurements, *, sample_index: int, notch: int | None = None,
                                   pcc_flags: int = 0) -> SensorFrame:
    """The frame of one PCC sample; a non-finite value (NaN = invalid in Measurements) clears its bit."""
    velocity, torque = _four(m.motor_velocity, "motor_velocity"), _four(m.motor_torque, "motor_torque")
    checked = [*zip(velocity, VALID_MOTOR_VELOCITY), *zip(torque, VALID_MOTOR_TORQUE),
               (m.radar_speed, VALID_RADAR), (m.acceleration, VALID_ACCELERATION), (m.pitch, VALID_PITCH),
               (m.pitch_rate, VALID_PITCH_RATE)]
    validity = sum(bit for value, bit in checked if math.isfinite(value))
    if notch is not None:
        validity |= VALID_NOTCH
    return SensorFrame(sample_time_ns=m.stamp_ns, sample_index=sample_index, motor_velocity=velocity,
                       motor_torque=torque, radar_speed=float(m.radar_speed), radar_time_ns=m.radar_stamp_ns,
                       acceleration=float(m.acceleration), pitch=float(m.pitch), pitch_rate=float(m.pitch_rate),
                       validity=validity, pcc_flags=pcc_flags, notch=0 if notch is None else notch)


@dataclass(frozen=True, slots=True)
class ContentCheck:
    """What checking a frame's contents against the contract cleared (docs/pcc-link.md)."""

    non_finite_values: int = 0        # values sent as valid that were NaN or +-inf
    notch_out_of_range: bool = False  # a notch outside NOTCH_MIN..NOTCH_MAX sent as valid

    def __bool__(self) -> bool:
        return bool(self.non_finite_values or self.notch_out_of_range)


def _valued_bits(frame: SensorFrame) -> list[tuple[float, int]]:
    """(value, validity bit) of every float field."""
    return [*zip(frame.motor_velocity, VALID_MOTOR_VELOCITY), *zip(frame.motor_torque, VALID_MOTOR_TORQUE),
            (frame.radar_speed, VALID_RADAR), (frame.acceleration, VALID_ACCELERATION), (frame.pitch, VALID_PITCH),
            (frame.pitch_rate, VALID_PITCH_RATE)]


def checked_sensor_frame(frame: SensorFrame) -> tuple[SensorFrame, ContentCheck]:
    """The frame with the validity bit of every field that breaks the contract cleared, and what was cleared.

    A value sent as valid must be finite, and a valid notch within NOTCH_MIN..NOTCH_MAX;
    otherwise its bit is cleared, so that the field reaches the graph as the contract's
    invalid marker (NaN; no notch) instead of as a reading.
    """
    cleared = sum(bit for value, bit in _valued_bits(frame) if frame.validity & bit and not math.isfinite(value))
    notch_bad = bool(frame.validity & VALID_NOTCH) and not NOTCH_MIN <= frame.notch <= NOTCH_MAX
    if notch_bad:
        cleared |= VALID_NOTCH
    if not cleared:
        return frame, ContentCheck()
    return (replace(frame, validity=frame.validity & ~cleared),
            ContentCheck(non_finite_values=(cleared & ~VALID_NOTCH).bit_count(), notch_out_of_range=notch_bad))


def measurements_from_sensor_frame(frame: SensorFrame) -> tuple[Measurements, int | None]:
    """(Measurements, notch or None): a field whose validity bit is clear becomes NaN.

    The frame's contents are checked first (checked_sensor_frame): a non-finite value or an
    out-of-range notch is invalid whatever its bit says. Lossless for Measurements made by
    sensor_frame_from_measurements, except that an infinite value (invalid) comes back as NaN.
    """
    measurements, notch, _ = checked_measurements(frame)
    return measurements, notch


def checked_measurements(frame: SensorFrame) -> tuple[Measurements, int | None, ContentCheck]:
    """measurements_from_sensor_frame, and what the content check cleared (the bridge counts it)."""
    frame, cleared = checked_sensor_frame(frame)

    def value(x: float, bit: int) -> float:
        return x if frame.validity & bit else math.nan

    m = Measurements(
        stamp_ns=frame.sample_time_ns,
        motor_velocity=np.array([value(x, b) for x, b in zip(frame.motor_velocity, VALID_MOTOR_VELOCITY)]),
        motor_torque=np.array([value(x, b) for x, b in zip(frame.motor_torque, VALID_MOTOR_TORQUE)]),
        radar_speed=value(frame.radar_speed, VALID_RADAR), radar_stamp_ns=frame.radar_time_ns,
        acceleration=value(frame.acceleration, VALID_ACCELERATION), pitch=value(frame.pitch, VALID_PITCH),
        pitch_rate=value(frame.pitch_rate, VALID_PITCH_RATE))
    return m, (frame.notch if frame.validity & VALID_NOTCH else None), cleared


def torque_command_frame_from_command(c: TorqueCommand, *, sample_index: int) -> TorqueCommandFrame:
    """The frame answering sample (c.stamp_ns, sample_index); the diagnostic fields stay in the graph."""
    return TorqueCommandFrame(sample_time_ns=c.stamp_ns, sample_index=sample_index,
                              torque_setpoint=_four(c.torque_setpoint, "torque_setpoint"), mode=c.mode,
                              fault_flags=c.fault_flags)


def torque_command_from_frame(frame: TorqueCommandFrame) -> TorqueCommand:
    """reaction_torque, slip_ratio_reference and detected_level are not sent: they come back 0."""
    return TorqueCommand(stamp_ns=frame.sample_time_ns, torque_setpoint=np.array(frame.torque_setpoint),
                         mode=frame.mode, fault_flags=frame.fault_flags)


# ---------------------------------------------------- sender and receiver
class TelegramSender:
    """Telegrams of one comId with the publisher's sequence counter: start, +1 each, wraps at 2**32."""

    def __init__(self, com_id: int, *, start: int = 0) -> None:
        self.com_id = com_id
        self._next = start % SEQUENCE_MODULUS

    @property
    def next_sequence_counter(self) -> int:
        return self._next

    def encode(self, dataset: bytes) -> bytes:
        telegram = encode_telegram(dataset, sequence_counter=self._next, com_id=self.com_id)
        self._next = (self._next + 1) % SEQUENCE_MODULUS
        return telegram


@dataclass(frozen=True, slots=True)
class ReceiverCounters:
    """Totals since the receiver was made. received = accepted + every rejection counter;
    lost counts skipped sequence counters (a late telegram that arrives after its gap was
    counted stays counted in lost and adds to out_of_order)."""

    received: int = 0         # datagrams handed to receive()
    accepted: int = 0         # datasets returned
    bad_fcs: int = 0          # header FCS mismatch
    format_errors: int = 0    # too short, protocolVersion, msgType, lengths, dataset size
    wrong_com_id: int = 0     # well-formed, another comId
    duplicates: int = 0       # same sequence counter as the last accepted one
    out_of_order: int = 0     # sequence counter older than the last accepted one
    lost: int = 0             # sequence counters skipped between accepted telegrams
    resyncs: int = 0          # accepted out of sequence: publisher restart (counter 0) or after a timeout


T = TypeVar("T")
_HALF = SEQUENCE_MODULUS // 2


class TelegramReceiver(Generic[T]):
    """Checks datagrams of one comId, returns their decoded datasets (or None) and counts.

    Sequence rule (serial-number arithmetic, RFC 1982, modulo 2**32): with d = seq - last,
    d == 1 is the next telegram, 0 < d < 2**31 a gap (d - 1 lost), d == 0 a duplicate and
    d >= 2**31 an old telegram; duplicates and old ones are dropped. The first telegram is
    accepted whatever its counter. A publisher restart is accepted at once when it starts
    from 0 (as TCNopen; 0 directly after 0xFFFFFFFF is the normal wrap); from any other
    counter it is accepted once no telegram was accepted for timeout_ns (this needs now_ns).
    """

    def __init__(self, com_id: int, *, decode: Callable[[bytes], T] | None = None,
                 timeout_ns: int = DEFAULT_TIMEOUT_NS, msg_types: Iterable[int] = (MSG_PD,)) -> None:
        if decode is None:
            if com_id not in DATASET_DECODERS:
                raise ValueError(f"no dataset layout for comId 0x{com_id:08x}: pass decode=")
            decode = DATASET_DECODERS[com_id]
        self.com_id, self.timeout_ns = com_id, timeout_ns
        self._decode, self._msg_types = decode, tuple(msg_types)
        self._counts = {name: 0 for name in ReceiverCounters.__dataclass_fields__}
        self.last_header: PdHeader | None = None
        self.last_error: str | None = None
        self._last_accepted_ns: int | None = None

    @property
    def counters(self) -> ReceiverCounters:
        return ReceiverCounters(**self._counts)

    def reset(self) -> None:
        """Forget the sequence state (the next telegram is accepted as a first one); counters stay."""
        self.last_header = None
        self._last_accepted_ns = None

    def age_ns(self, now_ns: int) -> int | None:
        """Time since the last accepted telegram, None before the first (or without now_ns so far)."""
        return None if self._last_accepted_ns is None else now_ns - self._last_accepted_ns

    def timed_out(self, now_ns: int) -> bool:
        """True when no telegram was accepted within timeout_ns (or none yet)."""
        age = self.age_ns(now_ns)
        return age is None or age > self.timeout_ns

    def receive(self, datagram: bytes, now_ns: int | None = None) -> T | None:
        """The decoded dataset, or None when the datagram is rejected or dropped (see counters)."""
        self._counts["received"] += 1
        try:
            header, dataset = decode_telegram(datagram, com_id=self.com_id, msg_types=self._msg_types)
            value = self._decode(dataset)
        except CodecError as error:
            key = ("bad_fcs" if isinstance(error, FcsError) else
                   "wrong_com_id" if isinstance(error, ComIdError) else "format_errors")
            return self._reject(key, str(error))
        verdict = self._sequence(header.sequence_counter, now_ns)
        if verdict is not None:
            what = "duplicate of" if verdict == "duplicates" else "older than"
            return self._reject(verdict, f"sequence counter {header.sequence_counter}: {what} the last accepted "
                                         f"{self.last_header.sequence_counter}")
        self._counts["accepted"] += 1
        self.last_header = header
        if now_ns is not None:
            self._last_accepted_ns = now_ns
        return value

    def _reject(self, key: str, message: str) -> None:
        self._counts[key] += 1
        self.last_error = message
        return None

    def _sequence(self, seq: int, now_ns: int | None) -> str | None:
        """None to accept (counting gaps and resyncs), else the counter of the drop."""
        if self.last_header is None:
            return None
        d = (seq - self.last_header.sequence_counter) % SEQUENCE_MODULUS
        if d == 1:
            return None
        if d != 0 and seq == 0:
            self._counts["resyncs"] += 1
            return None
        if 0 < d < _HALF:
            self._counts["lost"] += d - 1
            return None
        if now_ns is not None and self._last_accepted_ns is not None \
                and now_ns - self._last_accepted_ns > self.timeout_ns:
            self._counts["resyncs"] += 1
            return None
        return "duplicates" if d == 0 else "out_of_order"
