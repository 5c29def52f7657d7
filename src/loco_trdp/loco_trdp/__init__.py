"""TRDP-format process data between the PCC and the graph, ROS-free; docs/pcc-link.md gives it byte by byte.

- `loco_trdp.telegram`: the 40-byte PD header, its FCS, the padded dataset (framing);
- `loco_trdp.datasets`: the sensor frame and the torque command, comIds, validity bits, PCC flags,
  content checks and conversions to loco_core signals;
- `loco_trdp.sequence`: the publisher's sequence counter and the subscriber's checks and counters;
- `loco_trdp.udp`: IPv4 endpoints, the route to a peer, a bound socket.

The bridge (loco_pcc_bridge) and the PCC emulator (loco_sim.pcc_emulator) both speak it; the
package namespace is its API (`import loco_trdp as trdp; trdp.encode_telegram(...)`).
"""

from loco_trdp.telegram import (
    CodecError, ComIdError, DEFAULT_TIMEOUT_NS, FcsError, FormatError, HEADER_SIZE, MAX_DATASET_LENGTH,
    MSG_PD, MSG_PE, MSG_PP, MSG_PR, MSG_TYPES, PD_UDP_PORT, PROTOCOL_VERSION, PROTOCOL_VERSION_MAJOR_MASK,
    PdHeader, SEQUENCE_MODULUS, decode_telegram, encode_telegram, header_fcs, padded_length)
from loco_trdp.datasets import (
    ContentCheck, DATASET_DECODERS, Four, PCC_COMMAND_MISSED, PCC_FALLBACK_ACTIVE, SENSOR_FRAME_COM_ID,
    SENSOR_FRAME_SIZE, SensorFrame, TORQUE_COMMAND_COM_ID, TORQUE_COMMAND_SIZE, TorqueCommandFrame,
    VALID_ACCELERATION, VALID_ALL, VALID_MOTOR_TORQUE, VALID_MOTOR_VELOCITY, VALID_NOTCH, VALID_PITCH,
    VALID_PITCH_RATE, VALID_RADAR, checked_measurements, checked_sensor_frame, decode_sensor_frame,
    decode_torque_command, encode_sensor_frame, encode_torque_command, measurements_from_sensor_frame,
    sensor_frame_from_measurements, torque_command_frame_from_command, torque_command_from_frame)
from loco_trdp.sequence import (
    ReceiverCounters, TelegramReceiver, TelegramSender)
from loco_trdp.udp import (
    Endpoint, LinkError, MAX_DATAGRAM, open_udp, route_address)

__all__ = [
    "CodecError", "ComIdError", "DEFAULT_TIMEOUT_NS", "FcsError", "FormatError", "HEADER_SIZE",
    "MAX_DATASET_LENGTH", "MSG_PD", "MSG_PE", "MSG_PP", "MSG_PR", "MSG_TYPES", "PD_UDP_PORT",
    "PROTOCOL_VERSION", "PROTOCOL_VERSION_MAJOR_MASK", "PdHeader", "SEQUENCE_MODULUS", "decode_telegram",
    "encode_telegram", "header_fcs", "padded_length", "ContentCheck", "DATASET_DECODERS", "Four",
    "PCC_COMMAND_MISSED", "PCC_FALLBACK_ACTIVE", "SENSOR_FRAME_COM_ID", "SENSOR_FRAME_SIZE", "SensorFrame",
    "TORQUE_COMMAND_COM_ID", "TORQUE_COMMAND_SIZE", "TorqueCommandFrame", "VALID_ACCELERATION", "VALID_ALL",
    "VALID_MOTOR_TORQUE", "VALID_MOTOR_VELOCITY", "VALID_NOTCH", "VALID_PITCH", "VALID_PITCH_RATE",
    "VALID_RADAR", "checked_measurements", "checked_sensor_frame", "decode_sensor_frame",
    "decode_torque_command", "encode_sensor_frame", "encode_torque_command", "measurements_from_sensor_frame",
    "sensor_frame_from_measurements", "torque_command_frame_from_command", "torque_command_from_frame",
    "ReceiverCounters", "TelegramReceiver", "TelegramSender", "Endpoint", "LinkError", "MAX_DATAGRAM",
    "open_udp", "route_address"
]
