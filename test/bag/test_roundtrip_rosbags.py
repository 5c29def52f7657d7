"""The rosbags type store built from the loco_msgs .msg files encodes every message type
exactly as rclpy does: rclpy CDR decodes through rosbags, rosbags CDR decodes through rclpy,
with every field intact, and the constants agree."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.ros  # rclpy is the oracle (conftest marks test/msgs, not test/bag)
rclpy_serialization = pytest.importorskip("rclpy.serialization")
deserialize_message, serialize_message = rclpy_serialization.deserialize_message, rclpy_serialization.serialize_message

from loco_bag import typestore as bagtypes  # noqa: E402 (after the rclpy check)
from msgs.msg_samples import ALL_TOPICS, LOCO_TOPICS, assert_same_fields, make_sample, type_name  # noqa: E402 (after the rclpy check)

TYPESTORE = bagtypes.typestore()
IDS = [t for t, _ in ALL_TOPICS]


def test_every_msg_file_is_registered_and_tested() -> None:
    names = bagtypes.msg_type_names()
    assert names, "no loco_msgs .msg files found"
    assert set(names) == {type_name(cls) for _, cls in LOCO_TOPICS}
    for name in names:
        assert name in TYPESTORE.types


@pytest.mark.parametrize(("topic", "msg_type"), ALL_TOPICS, ids=IDS)
def test_rclpy_cdr_decodes_in_rosbags(topic: str, msg_type: type) -> None:
    sent = make_sample(msg_type)
    decoded = TYPESTORE.deserialize_cdr(serialize_message(sent), type_name(msg_type))
    assert_same_fields(sent, decoded)


@pytest.mark.parametrize(("topic", "msg_type"), ALL_TOPICS, ids=IDS)
def test_rosbags_cdr_roundtrips_and_decodes_in_rclpy(topic: str, msg_type: type) -> None:
    sent = make_sample(msg_type)
    name = type_name(msg_type)
    as_rosbags = TYPESTORE.deserialize_cdr(serialize_message(sent), name)
    raw = bytes(TYPESTORE.serialize_cdr(as_rosbags, name))

    assert_same_fields(sent, TYPESTORE.deserialize_cdr(raw, name))
    decoded = deserialize_message(raw, msg_type)
    assert_same_fields(sent, decoded)
    assert decoded == sent


@pytest.mark.parametrize(("topic", "msg_type"), LOCO_TOPICS, ids=[t for t, _ in LOCO_TOPICS])
def test_constants_agree(topic: str, msg_type: type) -> None:
    rosbags_cls = TYPESTORE.types[type_name(msg_type)]
    constants = {k: v for k, v in vars(rosbags_cls).items() if k.isupper() and not k.startswith("_")}
    assert constants, f"{type_name(msg_type)} has no constants"
    for key, value in constants.items():
        assert getattr(msg_type, key) == value, key


def test_documented_constant_values() -> None:
    from loco_msgs.msg import AdhesionEstimate, NotchCommand, SimGroundTruth, SimStatus, TorqueCommand

    assert (NotchCommand.NOTCH_MIN, NotchCommand.NOTCH_MAX) == (0, 8)
    assert (AdhesionEstimate.SIMPLIFIED, AdhesionEstimate.FULL) == (0, 1)
    flags = [
        AdhesionEstimate.RADAR_STALE,
        AdhesionEstimate.RADAR_INVALID,
        AdhesionEstimate.IMU_INVALID,
        AdhesionEstimate.MOTOR_INVALID,
        AdhesionEstimate.NOT_CONVERGED,
        AdhesionEstimate.MEASUREMENT_REJECTED,
    ]
    assert (AdhesionEstimate.OK, flags) == (0, [1, 2, 4, 8, 16, 32])
    levels = [
        TorqueCommand.LEVEL_UNKNOWN,
        TorqueCommand.LEVEL_WET,
        TorqueCommand.LEVEL_DRY,
        TorqueCommand.LEVEL_LOW,
        TorqueCommand.LEVEL_VERY_LOW,
    ]
    assert levels == [0, 1, 2, 3, 4]
    assert [
        getattr(SimGroundTruth, n) for n in ("LEVEL_UNKNOWN", "LEVEL_WET", "LEVEL_DRY", "LEVEL_LOW", "LEVEL_VERY_LOW")
    ] == levels
    assert [TorqueCommand.MODE_TRACTIVE_EFFORT, TorqueCommand.MODE_SLIP_CONTROL, TorqueCommand.MODE_FALLBACK] == [
        0,
        1,
        2,
    ]
    assert [
        TorqueCommand.FAULT_NONE,
        TorqueCommand.FAULT_ESTIMATE_INVALID,
        TorqueCommand.FAULT_ESTIMATE_STALE,
        TorqueCommand.FAULT_INPUT_NAN,
    ] == [0, 1, 2, 4]
    assert (SimGroundTruth.SIM_OK, SimGroundTruth.SIM_FALLBACK_TORQUE) == (0, 1)
    assert (SimStatus.LOCKSTEP, SimStatus.REALTIME, SimStatus.REPLAY) == (0, 1, 2)
