"""The generated CDR codecs (loco_bag.cdr_codegen, used by loco_bag.cdr) against two oracles:
rosbags (byte for byte) and rclpy's own serialiser (Fast CDR: each decodes what the other encodes). Every message
type of the graph, with every
field filled with distinct values, and with empty and odd-length strings and sequences, which
move every later field's alignment."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.ros  # rclpy is the oracle (conftest marks test/msgs, not test/bag)
rclpy_serialization = pytest.importorskip("rclpy.serialization")
deserialize_message, serialize_message = rclpy_serialization.deserialize_message, rclpy_serialization.serialize_message

from loco_bag import cdr  # noqa: E402 (after the rclpy check)
from loco_bag.cdr_codegen import codec  # noqa: E402 (after the rclpy check)
from loco_bag.typestore import shared_typestore  # noqa: E402 (after the rclpy check)
from msgs.msg_samples import ALL_TOPICS, assert_same_fields, make_sample, type_name  # noqa: E402 (after the rclpy check)

STORE = shared_typestore()
IDS = [t for t, _ in ALL_TOPICS]


def _variants(msg_type: type):
    """The filled sample, and the same with every string and sequence shortened or emptied."""
    yield make_sample(msg_type)
    for text, length in (("", 0), ("abcdefg", 1), ("a" * 13, 3)):
        msg = make_sample(msg_type)
        _reshape(msg, text, length)
        yield msg


def _reshape(msg, text: str, length: int) -> None:
    for name, field_type in msg.get_fields_and_field_types().items():
        value = getattr(msg, name)
        if field_type == "string":
            setattr(msg, name, text)
        elif field_type.startswith("sequence<"):
            setattr(msg, name, list(value)[:length] if length <= len(value) else list(value) * length)
        elif "/" in field_type and not field_type.endswith("]"):
            _reshape(value, text, length)


@pytest.mark.parametrize(("topic", "msg_type"), ALL_TOPICS, ids=IDS)
def test_generated_codec_exists_for_every_topic_type(topic: str, msg_type: type) -> None:
    assert codec(STORE, type_name(msg_type)) is not None


@pytest.mark.parametrize(("topic", "msg_type"), ALL_TOPICS, ids=IDS)
def test_encode_is_byte_for_byte_rosbags_and_decodes_in_rclpy(topic: str, msg_type: type) -> None:
    # Not compared byte for byte with rclpy: Fast CDR leaves its padding bytes uninitialised.
    name = type_name(msg_type)
    for sent in _variants(msg_type):
        as_wire = cdr.from_cdr(serialize_message(sent), name)
        encoded = cdr.to_cdr(as_wire)
        assert encoded == bytes(STORE.serialize_cdr(as_wire, name))
        assert_same_fields(sent, deserialize_message(encoded, msg_type))


@pytest.mark.parametrize(("topic", "msg_type"), ALL_TOPICS, ids=IDS)
def test_decode_gives_every_field(topic: str, msg_type: type) -> None:
    name = type_name(msg_type)
    for sent in _variants(msg_type):
        decoded = cdr.from_cdr(serialize_message(sent), name)
        assert type(decoded) is STORE.types[name]
        assert_same_fields(sent, decoded)


def test_trailing_bytes_are_ignored_as_fast_cdr_does() -> None:
    """rclpy sizes an all-empty JointState with the alignment its empty float64 sequences would
    need: 8 bytes more than the message (rosbags rejects it; Fast CDR and we read it)."""
    from sensor_msgs.msg import JointState

    data = serialize_message(JointState())
    decoded = cdr.from_cdr(data, "sensor_msgs/msg/JointState")
    assert decoded.header.frame_id == "" and list(decoded.name) == [] and decoded.effort.size == 0
    assert len(data) > len(cdr.to_cdr(decoded)) + 3


@pytest.mark.parametrize(("topic", "msg_type"), ALL_TOPICS, ids=IDS)
def test_malformed_payloads_raise(topic: str, msg_type: type) -> None:
    data = serialize_message(make_sample(msg_type))
    name = type_name(msg_type)
    for bad in (data[:-8], data[: len(data) // 2], data[:3], b"\x07\x07" + data[2:]):
        with pytest.raises(Exception):  # noqa: B017 (rosbags' and the generated decoder's errors differ)
            cdr.from_cdr(bad, name)
