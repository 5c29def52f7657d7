"""The link's two PD datasets (the PCC's sensor frame, the graph's torque command), their comIds,
validity bits and PCC flags, and their conversions to and from loco_core's signals.

A receiver never guesses a layout: each layout version has its own comId. Big-endian, as
the telegram (loco_trdp.telegram).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from loco_core.signals import NOTCH_MAX, NOTCH_MIN, Measurements, TorqueCommand
from loco_trdp.telegram import CodecError, FormatError

# ---------------------------------------------------------------- datasets
# Our own block of comIds (not registered anywhere): 0x4C4F ('LO') | dataset << 8 | layout version.
# Any change of a layout takes a new comId; a receiver never guesses a layout.
SENSOR_FRAME_COM_ID = 0x4C4F0001  # PCC -> graph, layout version 1
TORQUE_COMMAND_COM_ID = 0x4C4F0101  # graph -> PCC, layout version 1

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
PCC_FALLBACK_ACTIVE = 0x0001  # fallback torque was applied (the watchdog had tripped)
PCC_COMMAND_MISSED = 0x0002  # no valid on-time command: torque held or fallback

# sample time, index; motor velocity[4], torque[4]; radar speed, radar time; acceleration, pitch,
# pitch rate; validity, pcc_flags, notch, 3 reserved bytes (sent 0, ignored)
_SENSOR_FRAME = struct.Struct(">QQ4d4ddQdddHHB3x")
# sample time, index (echoed); torque setpoint[4]; mode, 1 reserved byte, fault_flags
_TORQUE_COMMAND = struct.Struct(">QQ4dBxH")
SENSOR_FRAME_SIZE = _SENSOR_FRAME.size  # 128
TORQUE_COMMAND_SIZE = _TORQUE_COMMAND.size  # 52

Four = tuple[float, float, float, float]


def _four(values: Any, name: str) -> Four:
    floats = tuple(float(v) for v in np.asarray(values, dtype=float).reshape(-1))
    if len(floats) != 4:
        raise CodecError(f"{name}: expected 4 values (axles 11, 12, 21, 22), got {len(floats)}")
    return floats[0], floats[1], floats[2], floats[3]


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """PCC -> graph, one per PCC tick. Units and sign conventions as loco_core.signals.Measurements.

    A field whose validity bit is clear carries no sample (its value is whatever was sent).
    """

    sample_time_ns: int
    sample_index: int
    motor_velocity: Four  # rad/s, motor shaft
    motor_torque: Four  # N m, applied
    radar_speed: float  # m/s
    radar_time_ns: int  # sample time of the radar speed
    acceleration: float  # m/s^2 along the track, gravity removed
    pitch: float  # rad, nose-up positive (beta + theta_V)
    pitch_rate: float  # rad/s, nose-up positive
    validity: int  # VALID_* bits
    pcc_flags: int = 0  # PCC_* bits
    notch: int = 0  # 0..8, valid when VALID_NOTCH is set

    def __post_init__(self) -> None:
        object.__setattr__(self, "motor_velocity", _four(self.motor_velocity, "motor_velocity"))
        object.__setattr__(self, "motor_torque", _four(self.motor_torque, "motor_torque"))


@dataclass(frozen=True, slots=True)
class TorqueCommandFrame:
    """Graph -> PCC, one per sensor frame; echoes the sample it answers."""

    sample_time_ns: int
    sample_index: int
    torque_setpoint: Four  # N m, motor side
    mode: int = 0  # loco_core.signals.MODE_*
    fault_flags: int = 0  # loco_core.signals.FAULT_*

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
    return _pack(
        _SENSOR_FRAME,
        "sensor frame",
        frame.sample_time_ns,
        frame.sample_index,
        *frame.motor_velocity,
        *frame.motor_torque,
        frame.radar_speed,
        frame.radar_time_ns,
        frame.acceleration,
        frame.pitch,
        frame.pitch_rate,
        frame.validity,
        frame.pcc_flags,
        frame.notch,
    )


def decode_sensor_frame(dataset: bytes) -> SensorFrame:
    _check_size(dataset, SENSOR_FRAME_SIZE, "sensor frame")
    v = _SENSOR_FRAME.unpack(dataset)
    return SensorFrame(v[0], v[1], v[2:6], v[6:10], *v[10:])


def encode_torque_command(frame: TorqueCommandFrame) -> bytes:
    return _pack(
        _TORQUE_COMMAND,
        "torque command",
        frame.sample_time_ns,
        frame.sample_index,
        *frame.torque_setpoint,
        frame.mode,
        frame.fault_flags,
    )


def decode_torque_command(dataset: bytes) -> TorqueCommandFrame:
    _check_size(dataset, TORQUE_COMMAND_SIZE, "torque command")
    v = _TORQUE_COMMAND.unpack(dataset)
    return TorqueCommandFrame(v[0], v[1], v[2:6], *v[6:])


DATASET_DECODERS: dict[int, Callable[[bytes], Any]] = {
    SENSOR_FRAME_COM_ID: decode_sensor_frame,
    TORQUE_COMMAND_COM_ID: decode_torque_command,
}


# ------------------------------------------------- loco_core conversions
def sensor_frame_from_measurements(
    m: Measurements, *, sample_index: int, notch: int | None = None, pcc_flags: int = 0
) -> SensorFrame:
    """The frame of one PCC sample; a non-finite value (NaN = invalid in Measurements) clears its bit."""
    velocity, torque = _four(m.motor_velocity, "motor_velocity"), _four(m.motor_torque, "motor_torque")
    checked = [
        *zip(velocity, VALID_MOTOR_VELOCITY),
        *zip(torque, VALID_MOTOR_TORQUE),
        (m.radar_speed, VALID_RADAR),
        (m.acceleration, VALID_ACCELERATION),
        (m.pitch, VALID_PITCH),
        (m.pitch_rate, VALID_PITCH_RATE),
    ]
    validity = sum(bit for value, bit in checked if math.isfinite(value))
    if notch is not None:
        validity |= VALID_NOTCH
    return SensorFrame(
        sample_time_ns=m.stamp_ns,
        sample_index=sample_index,
        motor_velocity=velocity,
        motor_torque=torque,
        radar_speed=float(m.radar_speed),
        radar_time_ns=m.radar_stamp_ns,
        acceleration=float(m.acceleration),
        pitch=float(m.pitch),
        pitch_rate=float(m.pitch_rate),
        validity=validity,
        pcc_flags=pcc_flags,
        notch=0 if notch is None else notch,
    )


@dataclass(frozen=True, slots=True)
class ContentCheck:
    """What checking a frame's contents against the contract cleared (docs/pcc-link.md)."""

    non_finite_values: int = 0  # values sent as valid that were NaN or +-inf
    notch_out_of_range: bool = False  # a notch outside NOTCH_MIN..NOTCH_MAX sent as valid

    def __bool__(self) -> bool:
        return bool(self.non_finite_values or self.notch_out_of_range)


def _valued_bits(frame: SensorFrame) -> list[tuple[float, int]]:
    """(value, validity bit) of every float field."""
    return [
        *zip(frame.motor_velocity, VALID_MOTOR_VELOCITY),
        *zip(frame.motor_torque, VALID_MOTOR_TORQUE),
        (frame.radar_speed, VALID_RADAR),
        (frame.acceleration, VALID_ACCELERATION),
        (frame.pitch, VALID_PITCH),
        (frame.pitch_rate, VALID_PITCH_RATE),
    ]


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
    return (
        replace(frame, validity=frame.validity & ~cleared),
        ContentCheck(non_finite_values=(cleared & ~VALID_NOTCH).bit_count(), notch_out_of_range=notch_bad),
    )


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
        radar_speed=value(frame.radar_speed, VALID_RADAR),
        radar_stamp_ns=frame.radar_time_ns,
        acceleration=value(frame.acceleration, VALID_ACCELERATION),
        pitch=value(frame.pitch, VALID_PITCH),
        pitch_rate=value(frame.pitch_rate, VALID_PITCH_RATE),
    )
    return m, (frame.notch if frame.validity & VALID_NOTCH else None), cleared


def torque_command_frame_from_command(c: TorqueCommand, *, sample_index: int) -> TorqueCommandFrame:
    """The frame answering sample (c.stamp_ns, sample_index); the diagnostic fields stay in the graph."""
    return TorqueCommandFrame(
        sample_time_ns=c.stamp_ns,
        sample_index=sample_index,
        torque_setpoint=_four(c.torque_setpoint, "torque_setpoint"),
        mode=c.mode,
        fault_flags=c.fault_flags,
    )


def torque_command_from_frame(frame: TorqueCommandFrame) -> TorqueCommand:
    """reaction_torque, slip_ratio_reference and detected_level are not sent: they come back 0."""
    return TorqueCommand(
        stamp_ns=frame.sample_time_ns,
        torque_setpoint=np.array(frame.torque_setpoint),
        mode=frame.mode,
        fault_flags=frame.fault_flags,
    )
