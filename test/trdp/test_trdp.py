"""loco_trdp: PD header, datasets, conversions, sender and receiver sequence rules and counters. No ROS."""

from __future__ import annotations

import dataclasses
import math
import struct
import zlib

import numpy as np
import pytest

from loco_core.signals import FAULT_ESTIMATE_STALE, FAULT_INPUT_NAN, MODE_FALLBACK, Measurements, TorqueCommand
import loco_trdp as c

# Captured from the TCNopen TRDP stack (sendHello, comId 4711) on 127.0.0.1:17224; copied from
# /work/shared/notes/trdp-reference-telegrams.md. Independent of our encoder.
GOLDEN = [
    (
        "00000000010050640000126700000000000000000000001200000000000000000000000072176eaa"
        "6c6f636f2050434320666565646261636b000000",
        0,
        18,
        0xAA6E1772,
        b"loco PCC feedback\x00",
    ),
    (
        "000000010100506400001267000000000000000000000018000000000000000000000000a7e1c3a6"
        "4a757374206120436f756e7465723a203030303030303030",
        1,
        24,
        0xA6C3E1A7,
        b"Just a Counter: 00000000",
    ),
    (
        "000000020100506400001267000000000000000000000018000000000000000000000000b250d4fd"
        "4a757374206120436f756e7465723a203030303030303031",
        2,
        24,
        0xFDD450B2,
        b"Just a Counter: 00000001",
    ),
]
NAN = math.nan


def patched(telegram: bytes, offset: int, fmt: str, value: int, refcs: bool = True) -> bytes:
    """telegram with one header field overwritten and (by default) a valid FCS again."""
    out = bytearray(telegram)
    struct.pack_into(fmt, out, offset, value)
    if refcs:
        struct.pack_into("<I", out, 36, zlib.crc32(bytes(out[:36])))
    return bytes(out)


def sample_measurements() -> Measurements:
    return Measurements(
        stamp_ns=12_345_678_901,
        motor_velocity=np.array([101.5, 101.25, -0.0, 1e-300]),
        motor_torque=np.array([3200.0, 3199.5, 3180.125, 2900.0]),
        radar_speed=22.375,
        radar_stamp_ns=12_340_000_000,
        acceleration=0.0625,
        pitch=-0.0071,
        pitch_rate=1.5e-4,
    )


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


# ------------------------------------------------------------------ header
def test_crc_vector():
    assert c.header_fcs(bytes(36)) == zlib.crc32(bytes(36))
    assert zlib.crc32(bytes(1432)) == 0x5A7F9F63


@pytest.mark.parametrize("hex_, seq, length, fcs, dataset", GOLDEN)
def test_golden_telegrams_decode(hex_, seq, length, fcs, dataset):
    telegram = bytes.fromhex(hex_)
    header, data = c.decode_telegram(telegram, com_id=4711)
    assert header == c.PdHeader(
        sequence_counter=seq,
        protocol_version=0x0100,
        msg_type=0x5064,
        com_id=4711,
        etb_topo_cnt=0,
        op_trn_topo_cnt=0,
        dataset_length=length,
        reserved=0,
        reply_com_id=0,
        reply_ip_address=0,
        header_fcs=fcs,
    )
    assert data == dataset
    assert c.header_fcs(telegram) == fcs


@pytest.mark.parametrize("hex_, seq, length, fcs, dataset", GOLDEN)
def test_golden_telegrams_encode_byte_for_byte(hex_, seq, length, fcs, dataset):
    assert c.encode_telegram(dataset, sequence_counter=seq, com_id=4711) == bytes.fromhex(hex_)


def test_padding_and_exact_length():
    telegram = bytes.fromhex(GOLDEN[0][0])
    assert len(telegram) == 60 and telegram[58:] == b"\0\0"
    with pytest.raises(c.FormatError, match="needs exactly 60"):
        c.decode_telegram(telegram + bytes(4))  # trailing bytes
    with pytest.raises(c.FormatError, match="needs exactly 60"):
        c.decode_telegram(telegram[:58])  # padding missing
    # padding content is ignored (documented): nonzero padding decodes to the same dataset
    assert c.decode_telegram(telegram[:58] + b"\xff\xff")[1] == GOLDEN[0][4]


def test_max_dataset_length():
    telegram = c.encode_telegram(bytes(range(256)) * 5 + bytes(152), sequence_counter=7, com_id=1)
    assert len(telegram) == 40 + 1432
    assert c.decode_telegram(telegram)[0].dataset_length == 1432
    with pytest.raises(c.CodecError, match="exceeds 1432"):
        c.encode_telegram(bytes(1433), sequence_counter=0, com_id=1)
    too_long = patched(c.encode_telegram(bytes(1432), sequence_counter=0, com_id=1), 20, ">I", 1436) + bytes(4)
    with pytest.raises(c.FormatError, match="datasetLength 1436 exceeds 1432"):
        c.decode_telegram(too_long)


def test_encode_rejects_out_of_range_fields():
    with pytest.raises(c.CodecError):
        c.encode_telegram(b"", sequence_counter=1 << 32, com_id=1)
    with pytest.raises(c.CodecError, match="msgType"):
        c.encode_telegram(b"", sequence_counter=0, com_id=1, msg_type=0x4D64)


REJECTIONS = [
    ("short", lambda t: t[:39], c.FormatError, "shorter than"),
    ("empty", lambda t: b"", c.FormatError, "shorter than"),
    ("bad FCS, header bit", lambda t: t[:9] + bytes([t[9] ^ 0x01]) + t[10:], c.FcsError, "FCS"),
    ("bad FCS, FCS bit", lambda t: t[:39] + bytes([t[39] ^ 0x80]) + t[40:], c.FcsError, "FCS"),
    ("version 0x0200", lambda t: patched(t, 4, ">H", 0x0200), c.FormatError, "protocolVersion"),
    ("version 0x0000", lambda t: patched(t, 4, ">H", 0x0000), c.FormatError, "protocolVersion"),
    ("msgType Pr", lambda t: patched(t, 6, ">H", c.MSG_PR), c.FormatError, "msgType"),
    ("msgType garbage", lambda t: patched(t, 6, ">H", 0x1234), c.FormatError, "msgType"),
    ("length field +4", lambda t: patched(t, 20, ">I", 22), c.FormatError, "needs exactly"),
    ("wrong comId", lambda t: patched(t, 8, ">I", c.TORQUE_COMMAND_COM_ID), c.ComIdError, "comId"),
]


@pytest.mark.parametrize("name, corrupt, error, match", REJECTIONS, ids=[r[0] for r in REJECTIONS])
def test_decode_rejects(name, corrupt, error, match):
    telegram = c.encode_telegram(bytes(range(18)), sequence_counter=5, com_id=c.SENSOR_FRAME_COM_ID)
    c.decode_telegram(telegram, com_id=c.SENSOR_FRAME_COM_ID)  # the uncorrupted one passes
    with pytest.raises(error, match=match):
        c.decode_telegram(corrupt(telegram), com_id=c.SENSOR_FRAME_COM_ID)


def test_bad_fcs_is_checked_before_the_fields():
    telegram = patched(bytes.fromhex(GOLDEN[1][0]), 4, ">H", 0x0200, refcs=False)
    with pytest.raises(c.FcsError):
        c.decode_telegram(telegram)


def test_minor_protocol_version_and_other_msg_types_accepted_when_asked():
    telegram = bytes.fromhex(GOLDEN[1][0])
    assert c.decode_telegram(patched(telegram, 4, ">H", 0x0101))[0].protocol_version == 0x0101
    pull_reply = patched(telegram, 6, ">H", c.MSG_PP)
    assert c.decode_telegram(pull_reply, msg_types=(c.MSG_PD, c.MSG_PP))[0].msg_type == 0x5070


# ---------------------------------------------------------------- datasets
def test_dataset_sizes_and_com_ids():
    assert (c.SENSOR_FRAME_SIZE, c.TORQUE_COMMAND_SIZE) == (128, 52)
    assert (c.SENSOR_FRAME_COM_ID, c.TORQUE_COMMAND_COM_ID) == (0x4C4F0001, 0x4C4F0101)


def test_sensor_frame_byte_layout_matches_docs():
    frame = c.SensorFrame(
        sample_time_ns=0x0102030405060708,
        sample_index=0x1112131415161718,
        motor_velocity=(1.0, 2.0, 3.0, 4.0),
        motor_torque=(5.0, 6.0, 7.0, 8.0),
        radar_speed=9.5,
        radar_time_ns=0x2122232425262728,
        acceleration=-0.25,
        pitch=0.125,
        pitch_rate=-2.0,
        validity=0x1ABC,
        pcc_flags=0x0003,
        notch=8,
    )
    data = c.encode_sensor_frame(frame)
    expected = (
        bytes.fromhex("0102030405060708 1112131415161718")
        + b"".join(struct.pack(">d", x) for x in (1, 2, 3, 4, 5, 6, 7, 8, 9.5))
        + bytes.fromhex("2122232425262728")
        + b"".join(struct.pack(">d", x) for x in (-0.25, 0.125, -2.0))
        + bytes.fromhex("1abc 0003 08 000000")
    )
    assert data == expected
    assert data[80:88] == struct.pack(">d", 9.5) and data[120:122] == b"\x1a\xbc" and data[124] == 8


def test_torque_command_byte_layout_matches_docs():
    frame = c.TorqueCommandFrame(
        sample_time_ns=1_000_000,
        sample_index=0xFFFFFFFFFFFFFFFF,
        torque_setpoint=(-1.5, 0.0, 2.0, 1e4),
        mode=2,
        fault_flags=0x0105,
    )
    expected = (
        bytes.fromhex("00000000000f4240 ffffffffffffffff")
        + b"".join(struct.pack(">d", x) for x in (-1.5, 0.0, 2.0, 1e4))
        + bytes.fromhex("02 00 0105")
    )
    assert c.encode_torque_command(frame) == expected


def test_sensor_frame_round_trip_with_invalid_fields():
    frame = c.SensorFrame(
        sample_time_ns=2**64 - 1,
        sample_index=3,
        motor_velocity=(NAN, 1.0, -math.inf, 2.0),
        motor_torque=(0.0, NAN, 3.0, 4.0),
        radar_speed=NAN,
        radar_time_ns=0,
        acceleration=NAN,
        pitch=0.5,
        pitch_rate=math.inf,
        validity=0x0F0F ^ 0x0011,
        pcc_flags=c.PCC_COMMAND_MISSED,
        notch=0,
    )
    data = c.encode_sensor_frame(frame)
    back = c.decode_sensor_frame(data)
    assert c.encode_sensor_frame(back) == data
    assert back.sample_time_ns == 2**64 - 1 and back.validity == 0x0F0F ^ 0x0011
    assert back.pcc_flags == c.PCC_COMMAND_MISSED
    assert math.isnan(back.motor_velocity[0]) and back.motor_velocity[2] == -math.inf
    assert math.isnan(back.radar_speed) and back.pitch_rate == math.inf


def test_torque_command_round_trip_with_nan():
    frame = c.TorqueCommandFrame(
        sample_time_ns=5,
        sample_index=4,
        torque_setpoint=(NAN, 1.0, -2.0, 3.0),
        mode=MODE_FALLBACK,
        fault_flags=FAULT_INPUT_NAN,
    )
    data = c.encode_torque_command(frame)
    back = c.decode_torque_command(data)
    assert c.encode_torque_command(back) == data
    assert math.isnan(back.torque_setpoint[0]) and back.torque_setpoint[1:] == (1.0, -2.0, 3.0)
    assert (back.mode, back.fault_flags, back.sample_index) == (MODE_FALLBACK, FAULT_INPUT_NAN, 4)


def test_dataset_decoders_reject_wrong_length():
    data = c.encode_sensor_frame(c.sensor_frame_from_measurements(sample_measurements(), sample_index=1))
    for wrong in (data[:-1], data + b"\0", b""):
        with pytest.raises(c.FormatError, match="expected 128"):
            c.decode_sensor_frame(wrong)
    with pytest.raises(c.FormatError, match="expected 52"):
        c.decode_torque_command(data[: 52 + 4])


def test_dataset_encoders_reject_bad_fields():
    with pytest.raises(c.CodecError, match="expected 4 values"):
        c.TorqueCommandFrame(sample_time_ns=0, sample_index=0, torque_setpoint=(1.0, 2.0, 3.0))
    with pytest.raises(c.CodecError, match="out of range"):
        c.encode_torque_command(c.TorqueCommandFrame(sample_time_ns=-1, sample_index=0, torque_setpoint=(0, 0, 0, 0)))
    with pytest.raises(c.CodecError, match="out of range"):
        c.encode_sensor_frame(c.sensor_frame_from_measurements(sample_measurements(), sample_index=0, notch=256))


# ----------------------------------------------------- loco_core conversion
def assert_measurements_equal(a: Measurements, b: Measurements) -> None:
    assert a.stamp_ns == b.stamp_ns and a.radar_stamp_ns == b.radar_stamp_ns
    np.testing.assert_array_equal(a.motor_velocity, b.motor_velocity)  # NaN == NaN here
    np.testing.assert_array_equal(a.motor_torque, b.motor_torque)
    for name in ("radar_speed", "acceleration", "pitch", "pitch_rate"):
        assert same(getattr(a, name), getattr(b, name)), name
    # bit-exact, including the sign of -0.0
    assert np.asarray(a.motor_velocity).tobytes() == np.asarray(b.motor_velocity).tobytes()


def through_the_wire(m: Measurements, notch: int | None) -> tuple[Measurements, int | None]:
    frame = c.sensor_frame_from_measurements(m, sample_index=42, notch=notch)
    return c.measurements_from_sensor_frame(c.decode_sensor_frame(c.encode_sensor_frame(frame)))


def test_measurements_round_trip_all_valid():
    m = sample_measurements()
    frame = c.sensor_frame_from_measurements(m, sample_index=42, notch=6, pcc_flags=c.PCC_FALLBACK_ACTIVE)
    assert frame.validity == c.VALID_ALL and frame.notch == 6 and frame.pcc_flags == c.PCC_FALLBACK_ACTIVE
    back, notch = through_the_wire(m, 6)
    assert notch == 6
    assert_measurements_equal(back, m)


def test_measurements_round_trip_invalid_fields():
    m = sample_measurements()
    m.motor_velocity[1] = NAN
    m.motor_torque[2] = NAN
    m.radar_speed, m.radar_stamp_ns = NAN, 0
    m.pitch_rate = NAN
    frame = c.sensor_frame_from_measurements(m, sample_index=0)
    assert frame.validity == c.VALID_ALL & ~(
        c.VALID_MOTOR_VELOCITY[1] | c.VALID_MOTOR_TORQUE[2] | c.VALID_RADAR | c.VALID_PITCH_RATE | c.VALID_NOTCH
    )
    back, notch = through_the_wire(m, None)
    assert notch is None
    assert_measurements_equal(back, m)


def test_cleared_bit_gives_nan_whatever_the_value():
    frame = c.SensorFrame(
        sample_time_ns=1,
        sample_index=1,
        motor_velocity=(1.0, 2.0, 3.0, 4.0),
        motor_torque=(5.0, 6.0, 7.0, 8.0),
        radar_speed=20.0,
        radar_time_ns=1,
        acceleration=0.1,
        pitch=0.2,
        pitch_rate=0.3,
        validity=c.VALID_MOTOR_VELOCITY[3] | c.VALID_PITCH,
        notch=5,
    )
    m, notch = c.measurements_from_sensor_frame(frame)
    assert notch is None
    np.testing.assert_array_equal(m.motor_velocity, [NAN, NAN, NAN, 4.0])
    assert np.isnan(m.motor_torque).all()
    assert math.isnan(m.radar_speed) and math.isnan(m.acceleration) and math.isnan(m.pitch_rate)
    assert m.pitch == 0.2 and m.radar_stamp_ns == 1


def test_torque_command_conversion():
    cmd = TorqueCommand(
        stamp_ns=777,
        torque_setpoint=np.array([1.25, -3.5, NAN, 0.0]),
        reaction_torque=9.0,
        slip_ratio_reference=0.1,
        detected_level=2,
        mode=MODE_FALLBACK,
        fault_flags=FAULT_INPUT_NAN | FAULT_ESTIMATE_STALE,
    )
    frame = c.torque_command_frame_from_command(cmd, sample_index=77)
    back = c.torque_command_from_frame(c.decode_torque_command(c.encode_torque_command(frame)))
    assert (back.stamp_ns, back.mode, back.fault_flags) == (777, MODE_FALLBACK, 6)
    np.testing.assert_array_equal(back.torque_setpoint, cmd.torque_setpoint)
    assert (back.reaction_torque, back.slip_ratio_reference, back.detected_level) == (0.0, 0.0, 0)  # not sent


# ------------------------------------------------------ sender and receiver
def sensor_telegram(seq: int, index: int | None = None) -> bytes:
    frame = c.sensor_frame_from_measurements(sample_measurements(), sample_index=seq if index is None else index)
    return c.encode_telegram(c.encode_sensor_frame(frame), sequence_counter=seq, com_id=c.SENSOR_FRAME_COM_ID)


def feed(receiver: c.TelegramReceiver, seqs, now_ns=None) -> list[int | None]:
    """sample_index of each accepted telegram, None for a dropped one."""
    out = []
    for seq in seqs:
        frame = receiver.receive(sensor_telegram(seq), now_ns)
        out.append(None if frame is None else frame.sample_index)
    return out


def counts(receiver: c.TelegramReceiver, **expected: int) -> bool:
    """Counters that differ from zero must be exactly `expected`; checks the received total too."""
    got = receiver.counters
    rejected = got.bad_fcs + got.format_errors + got.wrong_com_id + got.duplicates + got.out_of_order
    assert got.received == got.accepted + rejected
    return {k: v for k, v in dataclasses.asdict(got).items() if v} == expected


def test_receiver_in_order_from_zero():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    assert feed(r, range(5)) == [0, 1, 2, 3, 4]
    assert counts(r, received=5, accepted=5)
    assert r.last_header.sequence_counter == 4 and r.last_error is None


def test_receiver_counts_lost():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    assert feed(r, [0, 1, 4, 5, 9]) == [0, 1, 4, 5, 9]
    assert counts(r, received=5, accepted=5, lost=5)


def test_receiver_drops_duplicates():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    assert feed(r, [0, 0, 1, 2, 2, 2, 3]) == [0, None, 1, 2, None, None, 3]
    assert counts(r, received=7, accepted=4, duplicates=3)
    assert "duplicate" in r.last_error


def test_receiver_drops_reordered():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    assert feed(r, [10, 11, 13, 12, 14, 11]) == [10, 11, 13, None, 14, None]
    assert counts(r, received=6, accepted=4, lost=1, out_of_order=2)
    assert "older than the last accepted 14" in r.last_error


def test_receiver_counts_fcs_corruption_then_gap():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    out = []
    for seq in range(6):
        telegram = bytearray(sensor_telegram(seq))
        if seq in (2, 3):
            telegram[17] ^= 0x10  # one bit of opTrnTopoCnt
        frame = r.receive(bytes(telegram))
        out.append(None if frame is None else frame.sample_index)
    assert out == [0, 1, None, None, 4, 5]
    assert counts(r, received=6, accepted=4, bad_fcs=2, lost=2)


def test_receiver_counts_format_and_com_id_errors():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    good = sensor_telegram(0)
    command = c.encode_telegram(bytes(52), sequence_counter=0, com_id=c.TORQUE_COMMAND_COM_ID)
    wrong_size = c.encode_telegram(bytes(124), sequence_counter=1, com_id=c.SENSOR_FRAME_COM_ID)
    for datagram in (
        good[:20],
        patched(good, 4, ">H", 0x0200),
        patched(good, 6, ">H", c.MSG_PE),
        good + bytes(4),
        wrong_size,
        command,
    ):
        assert r.receive(datagram) is None
    assert counts(r, received=6, format_errors=5, wrong_com_id=1)
    assert r.receive(good).sample_index == 0  # nothing above moved the sequence state
    assert counts(r, received=7, accepted=1, format_errors=5, wrong_com_id=1)


def test_receiver_sequence_wrap():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    top = 0xFFFFFFFF
    assert feed(r, [top - 1, top, 0, 1, top, 3]) == [top - 1, top, 0, 1, None, 3]
    assert counts(r, received=6, accepted=5, out_of_order=1, lost=1)  # 2 lost; 0 after top is no restart


def test_receiver_gap_across_wrap_and_half_range():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    assert feed(r, [0xFFFFFFF0, 5]) == [0xFFFFFFF0, 5]
    assert counts(r, received=2, accepted=2, lost=0x15 - 1)
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    assert feed(r, [1, 1 + 2**31]) == [1, None]  # exactly half: older
    assert counts(r, received=2, accepted=1, out_of_order=1)


def test_receiver_publisher_restart_from_zero():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    assert feed(r, [500, 501, 0, 1, 2, 501]) == [500, 501, 0, 1, 2, 501]
    assert counts(r, received=6, accepted=6, resyncs=1, lost=498)


def test_receiver_resyncs_after_timeout_only():
    ms = 1_000_000
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID, timeout_ns=100 * ms)
    assert r.age_ns(0) is None and r.timed_out(0)
    assert feed(r, [700], now_ns=0) == [700]
    assert r.age_ns(40 * ms) == 40 * ms and not r.timed_out(100 * ms) and r.timed_out(100 * ms + 1)
    assert feed(r, [300], now_ns=50 * ms) == [None]  # old, within the timeout
    assert feed(r, [301], now_ns=100 * ms) == [None]  # age == timeout: not yet
    assert feed(r, [302, 303], now_ns=100 * ms + 1) == [302, 303]  # restarted publisher taken up
    assert counts(r, received=5, accepted=3, out_of_order=2, resyncs=1)
    assert r.age_ns(100 * ms + 1) == 0


def test_receiver_reset_and_unknown_com_id():
    r = c.TelegramReceiver(c.SENSOR_FRAME_COM_ID)
    feed(r, [9, 8])
    r.reset()
    assert feed(r, [8]) == [8]
    assert counts(r, received=3, accepted=2, out_of_order=1)
    with pytest.raises(ValueError, match="no dataset layout"):
        c.TelegramReceiver(4711)
    golden = c.TelegramReceiver(4711, decode=bytes)
    assert [golden.receive(bytes.fromhex(g[0])) for g in GOLDEN] == [g[4] for g in GOLDEN]
    assert counts(golden, received=3, accepted=3)


def test_sender_counts_and_wraps():
    sender = c.TelegramSender(c.TORQUE_COMMAND_COM_ID, start=0xFFFFFFFE)
    r = c.TelegramReceiver(c.TORQUE_COMMAND_COM_ID)
    seqs = []
    for index in range(4):
        frame = c.TorqueCommandFrame(sample_time_ns=index * 1000, sample_index=index, torque_setpoint=(index,) * 4)
        telegram = sender.encode(c.encode_torque_command(frame))
        assert len(telegram) == 40 + 52
        assert r.receive(telegram).sample_index == index
        seqs.append(r.last_header.sequence_counter)
    assert seqs == [0xFFFFFFFE, 0xFFFFFFFF, 0, 1] and sender.next_sequence_counter == 2
    assert counts(r, received=4, accepted=4)


def test_sender_default_starts_at_zero():
    sender = c.TelegramSender(4711)
    assert sender.encode(GOLDEN[0][4]) == bytes.fromhex(GOLDEN[0][0])


# ------------------------------------------------------------------ fuzz: nothing invalid is ever published as valid
