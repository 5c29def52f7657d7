"""loco_bag.cdr_columns against rosbags: n messages encoded at once are the bytes of n serialize_cdr
calls, and decoded at once they are the fields deserialize_cdr gives, for every per-sample type the
offline bag writes, with distinct values in every field."""

from __future__ import annotations

import numpy as np
import pytest

from loco_core import messages as m
from loco_core.signals import Estimate, Measurements, TorqueCommand
from loco_bag.cdr import wire_types as t
from loco_bag.cdr_columns import RecordLayout, stamp_columns, stamps_ns
from loco_bag.typestore import shared_typestore

STORE = shared_typestore()
N = 7


def _messages(kind: str, rng) -> list:
    out = []
    for k in range(N):
        stamp = 1_700_000_000_123_456_789 + k * 1_000_001
        v = rng.standard_normal(40)
        meas = Measurements(
            stamp_ns=stamp,
            motor_velocity=v[:4],
            motor_torque=v[4:8],
            radar_speed=v[8],
            radar_stamp_ns=stamp,
            acceleration=v[9],
            pitch=v[10] * 0.01,
            pitch_rate=v[11],
        )
        if kind == "motor_feedback":
            out.append(m.motor_feedback_msg(t, meas))
        elif kind == "radar":
            out.append(m.radar_msg(t, v[8], stamp, 0.01))
        elif kind == "imu":
            out.append(m.imu_msg(t, meas, 9.81, 1e-4, 2e-4, 3e-4))
        elif kind == "estimate":
            e = Estimate(stamp, *v[12:16], *v[16:36].reshape(5, 4), status=k * 9)
            out.append(m.estimate_msg(t, e, "full"))
        elif kind == "torque_command":
            out.append(m.torque_command_msg(t, TorqueCommand(stamp, v[:4], v[4], v[5], k % 5, k % 3, k)))
        elif kind == "notch":
            out.append(m.notch_msg(t, stamp, k))
    return out


KINDS = ("motor_feedback", "radar", "imu", "estimate", "torque_command", "notch")


@pytest.mark.parametrize("kind", KINDS)
def test_batch_encode_and_decode_are_rosbags_byte_for_byte(kind):
    msgs = _messages(kind, np.random.default_rng(len(kind)))
    type_name = msgs[0].__msgtype__
    layout = RecordLayout.of(msgs[0])
    serialised = [bytes(STORE.serialize_cdr(msg, type_name)) for msg in msgs]
    records = layout.decode(b"".join(serialised))
    assert records.shape == (N,) and layout.matches(records).all()
    np.testing.assert_array_equal(stamps_ns(records), [m.stamp_of(msg) for msg in msgs])
    for name in layout.fields:
        expected = []
        for raw in serialised:
            value = STORE.deserialize_cdr(raw, type_name)
            for part in name.split("."):
                value = getattr(value, part)
            expected.append(value)
        np.testing.assert_array_equal(records[name], np.array(expected), err_msg=name)
    stamps = [m.stamp_of(msg) for msg in msgs]
    columns = {name: records[name].copy() for name in layout.fields}
    columns.update(stamp_columns(stamps))
    assert layout.encode(N, columns).tobytes() == b"".join(serialised)


def test_a_message_with_other_strings_does_not_match():
    meas = Measurements(stamp_ns=5, motor_velocity=np.ones(4), motor_torque=np.ones(4))
    layout = RecordLayout.of(m.motor_feedback_msg(t, meas))
    other = m.motor_feedback_msg(t, meas)
    other.name = ["motor_A1", "motor_12", "motor_21", "motor_22"]  # same length, other text
    data = bytes(STORE.serialize_cdr(other, other.__msgtype__))
    assert len(data) == layout.size and not layout.matches(layout.decode(data)).any()
