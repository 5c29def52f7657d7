"""The estimator's input synchronisation (loco_estimator.sync): stamp and latest modes, bounded buffers."""

from __future__ import annotations

import pytest

from loco_estimator.sync import InputSync

P = 1_000_000  # 1 kHz
RADAR_EVERY = 10  # 100 Hz radar


def stamps(ready):
    return [frame for frame, _, _ in ready]


def test_stamp_mode_waits_for_the_imu_of_each_frame_whatever_the_arrival_order():
    sync = InputSync("stamp", period_ns=P, radar_every=RADAR_EVERY)
    assert sync.add_frame(1 * P, "f1") == []  # no IMU yet (and no radar due at 1)
    assert sync.add_imu(1 * P, "i1") == [("f1", None, "i1")]
    assert sync.add_imu(2 * P, "i2") == []  # IMU before its frame
    assert sync.add_frame(2 * P, "f2") == [("f2", None, "i2")]


def test_stamp_mode_waits_for_a_due_radar_sample_and_uses_the_newest_not_after_the_frame():
    sync = InputSync("stamp", period_ns=P, radar_every=RADAR_EVERY)
    sync.add_imu(10 * P, "i10")
    assert sync.add_frame(10 * P, "f10") == []  # radar due at period 10
    assert sync.add_radar(10 * P, "r10") == [("f10", "r10", "i10")]
    sync.add_radar(20 * P, "r20")  # a newer radar sample arrives early
    sync.add_imu(11 * P, "i11")
    assert sync.add_frame(11 * P, "f11") == [("f11", "r10", "i11")]  # not r20: it is after the frame


def test_frames_come_out_in_order_once_the_head_is_complete():
    sync = InputSync("stamp", period_ns=P, radar_every=RADAR_EVERY)
    sync.add_frame(1 * P, "f1")
    sync.add_frame(2 * P, "f2")
    assert sync.add_imu(2 * P, "i2") == []  # f1 still waits: order kept
    assert stamps(sync.add_imu(1 * P, "i1")) == ["f1", "f2"]
    assert sync.waiting == 0


def test_latest_mode_takes_what_has_arrived():
    sync = InputSync("latest", period_ns=P, radar_every=RADAR_EVERY)
    assert sync.add_frame(1 * P, "f1") == [("f1", None, None)]
    sync.add_radar(1 * P, "r1")
    sync.add_imu(1 * P, "i1")
    sync.add_imu(2 * P, "i2")
    assert sync.add_frame(2 * P, "f2") == [("f2", "r1", "i2")]


def test_a_frame_whose_imu_never_comes_is_dropped_once_the_buffer_is_full():
    sync = InputSync("stamp", period_ns=P, radar_every=RADAR_EVERY, keep=5)
    sync.add_frame(1 * P, "f1")  # its IMU sample is lost
    for k in range(2, 7):
        sync.add_imu(k * P, f"i{k}")
        sync.add_frame(k * P, f"f{k}")
    assert sync.dropped_frames == 1 and sync.waiting == 0  # f1 dropped, f2..f6 went through
    assert len(sync._imu) <= 5 and len(sync._radar) <= 5


def test_imu_samples_are_bounded_while_no_frame_comes():
    sync = InputSync("stamp", period_ns=P, radar_every=RADAR_EVERY, keep=3)
    for k in range(100):
        sync.add_imu(k * P, k)
        sync.add_radar(k * P, k)
    assert len(sync._imu) == 3 and len(sync._radar) == 3


def test_bad_arguments():
    with pytest.raises(ValueError, match="sync mode"):
        InputSync("fastest", period_ns=P, radar_every=1)
    with pytest.raises(ValueError, match="positive"):
        InputSync("stamp", period_ns=0, radar_every=1)
