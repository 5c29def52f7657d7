"""The bridge's side of the PCC link over loopback (127.0.0.1): what is published, sent, counted; no ROS."""

from __future__ import annotations

import math
import socket
import struct
import time
from dataclasses import replace

import numpy as np
import pytest

from link_helpers import PERIOD_NS, RADAR_EVERY, FakeClock, FakePcc, corrupt_fcs, measurements, telegram, with_com_id
import loco_trdp as c
from loco_core.signals import MODE_FALLBACK, MODE_SLIP_CONTROL, NOTCH_MAX, NOTCH_MIN, Measurements
from loco_pcc_bridge.link import LinkConfig, TrdpPort, SampleFreshness
from loco_trdp.udp import Endpoint, LinkError, open_udp, route_address

TIMEOUT_NS = 100_000_000


@pytest.fixture
def pcc():
    fake = FakePcc()
    yield fake
    fake.close()


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture
def link(pcc, clock):
    link = TrdpPort(
        LinkConfig(
            local=Endpoint("127.0.0.1", 0),
            pcc=Endpoint("127.0.0.1", pcc.port),
            period_ns=PERIOD_NS,
            timeout_ns=TIMEOUT_NS,
            zero_torque_ns=0,
        ),
        clock=clock,
    )
    link.open()
    yield link
    link.close()


def receive(link, block_s=None):
    """What the link publishes of what has arrived (waiting up to block_s for a first datagram)."""
    return link.read_sample(None if block_s is None else link.clock() + int(block_s * 1e9))


def deliver(link, pcc, clock, datagrams, *, step_ns=PERIOD_NS, answer=False):
    """Send each datagram and receive it at once, the clock moving one period each: the published samples
    (with `answer`, each answered by a command)."""
    out = []
    for data in datagrams:
        clock.advance(step_ns)
        pcc.send(data, link.bound.port)
        sample = receive(link, 1.0)
        if sample is not None:
            out.append(sample)
            if answer:
                assert link.write_command(sample.stamp_ns, [1.0] * 4, MODE_SLIP_CONTROL, 0)
    return out


def same(a, b) -> bool:
    a, b = np.atleast_1d(np.asarray(a, dtype=float)), np.atleast_1d(np.asarray(b, dtype=float))
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


# ------------------------------------------------------------------ published samples
def test_in_order_frames_are_published_once_each_with_their_values(link, pcc, clock):
    samples = deliver(link, pcc, clock, [telegram(k) for k in range(25)], answer=True)
    assert [s.sample_index for s in samples] == list(range(25))
    for k, s in enumerate(samples):
        expected = measurements(k)
        assert s.stamp_ns == expected.stamp_ns
        for name in ("motor_velocity", "motor_torque", "radar_speed", "acceleration", "pitch", "pitch_rate"):
            assert same(getattr(s.measurements, name), getattr(expected, name)), name
        assert s.radar_new == (k % RADAR_EVERY == 0)  # a radar sample is published once, on its first frame
    assert [s.notch_changed for s in samples] == [True] + [False] * 24
    assert link.counters.published == 25 and link.status().state == "OK"


def test_invalid_fields_are_nan_and_a_missing_notch_is_not_published(link, pcc, clock):
    frame = c.sensor_frame_from_measurements(measurements(0), sample_index=0, notch=None)
    frame = c.SensorFrame(
        **{
            **{f: getattr(frame, f) for f in frame.__dataclass_fields__},
            "validity": frame.validity & ~(c.VALID_MOTOR_VELOCITY[1] | c.VALID_RADAR | c.VALID_PITCH),
        }
    )
    (sample,) = deliver(
        link,
        pcc,
        clock,
        [c.encode_telegram(c.encode_sensor_frame(frame), sequence_counter=0, com_id=c.SENSOR_FRAME_COM_ID)],
    )
    assert math.isnan(sample.measurements.motor_velocity[1]) and math.isnan(sample.measurements.radar_speed)
    assert math.isnan(sample.measurements.pitch) and sample.measurements.motor_velocity[0] == 100.0
    assert sample.notch is None and not sample.notch_changed


def test_notch_change_is_flagged_once(link, pcc, clock):
    notches = [8, 8, 5, 5, 5, 8]
    samples = deliver(link, pcc, clock, [telegram(k, notch=n) for k, n in enumerate(notches)])
    assert [s.notch_changed for s in samples] == [True, False, True, False, False, True]


def test_dropped_telegrams_are_counted_lost_and_never_filled_in(link, pcc, clock):
    sent = [k for k in range(12) if k not in (3, 4, 9)]
    samples = deliver(link, pcc, clock, [telegram(k) for k in sent])
    assert [s.sample_index for s in samples] == sent  # nothing published for 3, 4, 9
    assert link.receiver.counters.lost == 3
    status = link.status()
    assert status.state == "WARN" and "3 lost" in status.message and status.values["lost"] == "3"


def test_duplicated_telegrams_are_published_once(link, pcc, clock):
    samples = deliver(link, pcc, clock, [telegram(0), telegram(1), telegram(1), telegram(2), telegram(2), telegram(3)])
    assert [s.sample_index for s in samples] == [0, 1, 2, 3]
    assert link.receiver.counters.duplicates == 2
    assert "2 duplicated" in link.status().message


def test_reordered_telegrams_late_one_is_dropped(link, pcc, clock):
    samples = deliver(link, pcc, clock, [telegram(k) for k in (0, 1, 3, 2, 4)])
    assert [s.sample_index for s in samples] == [0, 1, 3, 4]
    counters = link.receiver.counters
    assert counters.out_of_order == 1 and counters.lost == 1
    assert "1 reordered" in link.status().message


@pytest.mark.parametrize(
    ("corrupt", "counter", "words"),
    [
        (corrupt_fcs, "bad_fcs", "FCS errors"),
        (lambda d: with_com_id(d, c.TORQUE_COMMAND_COM_ID), "wrong_com_id", "wrong comId"),
        (lambda d: d[:-4], "format_errors", "format errors"),  # too short for its datasetLength
        (lambda d: d + bytes(4), "format_errors", "format errors"),  # trailing bytes
        (lambda d: d[:30], "format_errors", "format errors"),  # shorter than the header
        (lambda d: d + bytes(1900), "format_errors", "format errors"),  # larger than any PD datagram
    ],
)
def test_rejected_telegrams_are_counted_not_published(link, pcc, clock, corrupt, counter, words):
    datagrams = [telegram(0), telegram(1), corrupt(telegram(2)), telegram(3)]
    samples = deliver(link, pcc, clock, datagrams)
    assert [s.sample_index for s in samples] == [0, 1, 3]
    assert getattr(link.receiver.counters, counter) == 1
    assert link.receiver.counters.received == 4
    status = link.status()
    assert status.state == "WARN" and words in status.message


def test_a_pcc_sending_only_unusable_telegrams_is_an_error(link, pcc, clock):
    deliver(link, pcc, clock, [with_com_id(telegram(k), 0x4C4F0002) for k in range(150)])
    status = link.status()
    assert link.counters.published == 0
    assert status.state == "ERROR" and "none usable" in status.message and "comId 0x4c4f0002" in status.message


def test_no_telegram_is_stale(link, clock):
    assert link.status().state == "STALE"
    assert "no sensor telegram yet" in link.status().message


def test_timeout_goes_stale_and_publishes_nothing_meanwhile(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(k) for k in range(5)], answer=True)
    assert link.status().state == "OK"
    clock.advance(TIMEOUT_NS + 1)
    assert receive(link, 0.01) is None
    status = link.status()
    assert status.state == "STALE" and "no sensor telegram for 0.10" in status.message


def test_delayed_old_telegram_after_a_timeout_is_not_published(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(k) for k in range(10)])
    clock.advance(2 * TIMEOUT_NS)
    # an old telegram (sample 4, sequence counter 4) turns up after the timeout: the receiver
    # resyncs on it, but its sample time is older than the last published one
    assert deliver(link, pcc, clock, [telegram(4)]) == []
    assert link.receiver.counters.resyncs == 1 and link.counters.backwards_sample_index == 1


def test_sample_delayed_by_more_than_the_timeout_is_not_published(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(k) for k in range(10)])
    # sample 10 arrives 150 ms after its time (every earlier one arrived a period after it)
    assert deliver(link, pcc, clock, [telegram(10)], step_ns=150_000_000) == []
    assert link.counters.stale_samples == 1
    # the next one, on time again (sent a period after its sample time), is published
    assert [s.sample_index for s in deliver(link, pcc, clock, [telegram(11, stamp_ns=160 * PERIOD_NS)])] == [11]


def test_publisher_restart_from_zero_is_published_at_once(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(k) for k in range(30)])
    restarted = deliver(link, pcc, clock, [telegram(k) for k in range(3)])  # counter and stamps from 0 again
    assert [s.sample_index for s in restarted] == [0, 1, 2]
    assert link.counters.restarts == 1 and restarted[0].notch_changed and restarted[0].radar_new


def test_backlog_publishes_the_newest_and_counts_the_rest_superseded(link, pcc, clock):
    for k in range(5):
        pcc.send(telegram(k), link.bound.port)
    clock.advance(PERIOD_NS)
    time.sleep(0.05)  # all five are waiting in the socket buffer (loopback)
    sample = receive(link, 1.0)
    assert sample.sample_index == 4 and link.counters.superseded == 4 and link.counters.published == 1
    assert sample.radar_new and sample.notch_changed  # relative to what was published before: nothing


# ------------------------------------------------------------------ commands
def test_command_for_the_newest_sample_is_sent_once_echoing_its_index(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(k) for k in range(7)])
    stamp = measurements(6).stamp_ns
    assert link.write_command(stamp, [1.0, 2.0, 3.0, 4.0], MODE_SLIP_CONTROL, 0)
    assert not link.write_command(stamp, [9.0, 9.0, 9.0, 9.0], MODE_SLIP_CONTROL, 0)  # one answer per sample
    (command,) = pcc.commands()
    assert (command.sample_time_ns, command.sample_index) == (stamp, 6)
    assert command.torque_setpoint == (1.0, 2.0, 3.0, 4.0) and command.mode == MODE_SLIP_CONTROL
    assert link.counters.commands_sent == 1 and link.counters.stale_commands == 1


def test_stale_command_is_not_sent(link, pcc, clock):
    assert not link.write_command(0, [1.0] * 4, 0, 0)  # nothing published yet
    deliver(link, pcc, clock, [telegram(k) for k in range(3)])
    assert not link.write_command(measurements(1).stamp_ns, [1.0] * 4, 0, 0)  # answers an older sample
    assert not link.write_command(12345, [1.0] * 4, 0, 0)  # answers no sample
    assert pcc.commands() == []
    status = link.status()
    assert link.counters.stale_commands == 3 and status.state == "WARN" and "3 stale commands" in status.message


def test_latency_is_receive_to_send_and_warns_above_the_period(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(0)])
    clock.advance(300_000)
    link.write_command(0, [1.0] * 4, 0, 0)
    status = link.status()
    assert status.values["latency_p50_s"] == "0.0003" and status.state == "OK"
    deliver(link, pcc, clock, [telegram(1)])
    clock.advance(2 * PERIOD_NS)
    link.write_command(PERIOD_NS, [1.0] * 4, 0, 0)
    status = link.status()
    assert status.state == "WARN" and "latency p99 2.00 ms above the PCC period" in status.message


def test_pcc_flags_missed_warns_and_fallback_is_an_error(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(0), telegram(1, flags=c.PCC_COMMAND_MISSED)])
    status = link.status()
    assert status.state == "WARN" and "1 periods the PCC missed a command" in status.message
    deliver(link, pcc, clock, [telegram(2, flags=c.PCC_COMMAND_MISSED | c.PCC_FALLBACK_ACTIVE)])
    status = link.status()
    assert status.state == "ERROR" and "fallback" in status.message and status.values["pcc_fallback"] == "1"


@pytest.fixture
def stopping_link(pcc):
    """A link on the real clock (stop() waits up to zero_torque_ns for a frame)."""
    link = TrdpPort(
        LinkConfig(
            local=Endpoint("127.0.0.1", 0),
            pcc=Endpoint("127.0.0.1", pcc.port),
            period_ns=PERIOD_NS,
            zero_torque_ns=200_000_000,
        )
    )
    link.open()
    yield link
    link.close()


def receive_all(link, count):
    samples = []
    while len(samples) < count:
        sample = receive(link, 1.0)
        samples += [sample] if sample is not None else []
    return samples


def test_stop_answers_the_unanswered_newest_sample_at_once(stopping_link, pcc):
    link, published = stopping_link, []
    pcc.send(telegram(0), link.bound.port)
    receive_all(link, 1)
    started = time.perf_counter()
    assert link.stop(published.append).sample_index == 0
    assert time.perf_counter() - started < 0.15  # no wait for another frame (that would take zero_torque_ns, 0.2 s)
    (command,) = pcc.commands()
    assert command.sample_index == 0 and command.torque_setpoint == (0.0,) * 4 and command.mode == MODE_FALLBACK
    assert published == [] and link.counters.zero_commands == 1 and link.counters.published == 1


def test_stop_answers_the_newest_waiting_frame_once_publishing_it_first(stopping_link, pcc):
    link, published = stopping_link, []
    pcc.send(telegram(0), link.bound.port)
    (first,) = receive_all(link, 1)
    assert link.write_command(first.stamp_ns, [5.0] * 4, MODE_SLIP_CONTROL, 0)
    for k in (1, 2, 3):
        pcc.send(telegram(k), link.bound.port)  # waiting when the stop comes
    time.sleep(0.05)
    final = link.stop(published.append)
    assert [s.sample_index for s in published] == [3] and final is published[0]
    commands = pcc.commands()
    assert [(cmd.sample_index, cmd.torque_setpoint[0], cmd.mode) for cmd in commands] == [
        (0, 5.0, MODE_SLIP_CONTROL),
        (3, 0.0, MODE_FALLBACK),
    ]  # no burst of answers to 1 and 2
    counters = link.counters
    assert counters.dropped_at_stop == 2 and counters.published == 2 and counters.zero_commands == 1
    assert not link.write_command(final.stamp_ns, [5.0] * 4, MODE_SLIP_CONTROL, 0)  # the graph's answer: too late


def test_stop_after_an_answered_sample_waits_for_the_next_frame(stopping_link, pcc):
    import threading

    link, published = stopping_link, []
    pcc.send(telegram(0), link.bound.port)
    (first,) = receive_all(link, 1)
    link.write_command(first.stamp_ns, [5.0] * 4, MODE_SLIP_CONTROL, 0)
    threading.Timer(0.02, lambda: pcc.send(telegram(1), link.bound.port)).start()  # the PCC's next tick
    assert link.stop(published.append).sample_index == 1
    assert [cmd.sample_index for cmd in pcc.commands()] == [0, 1] and len(published) == 1


def test_stop_without_any_frame_sends_nothing(pcc):
    link = TrdpPort(
        LinkConfig(
            local=Endpoint("127.0.0.1", 0),
            pcc=Endpoint("127.0.0.1", pcc.port),
            period_ns=PERIOD_NS,
            zero_torque_ns=20_000_000,
        )
    )
    link.open()
    try:
        assert link.stop(lambda sample: None) is None
        assert pcc.commands() == [] and link.counters.zero_commands == 0
    finally:
        link.close()


# ------------------------------------------------------------------ only the PCC is heard
def other_sender(host: str = "127.0.0.1") -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, 0))
    return sock


def test_frames_from_another_port_are_dropped_when_the_source_port_is_set(pcc, clock):
    link = TrdpPort(
        LinkConfig(
            local=Endpoint("127.0.0.1", 0), pcc=Endpoint("127.0.0.1", 9), period_ns=PERIOD_NS, pcc_source_port=pcc.port
        ),
        clock=clock,
    )
    link.open()
    intruder = other_sender()
    try:
        assert deliver(link, pcc, clock, [telegram(0)])[0].sample_index == 0
        intruder.sendto(telegram(1), ("127.0.0.1", link.bound.port))
        clock.advance(PERIOD_NS)
        assert receive(link, 1.0) is None
        assert not link.write_command(measurements(1).stamp_ns, [1.0] * 4, 0, 0)  # nothing to answer
        assert link.counters.foreign_port == 1 and link.receiver.counters.received == 1
        assert "1 datagrams from another port" in link.status().message
    finally:
        intruder.close()
        link.close()


def test_frames_from_another_address_are_dropped(link, pcc, clock):
    intruder = other_sender("127.0.0.2")  # loopback answers the whole 127/8
    try:
        intruder.sendto(telegram(0), ("127.0.0.1", link.bound.port))
        assert receive(link, 1.0) is None and link.counters.foreign_address == 1
        assert link.counters.published == 0 and link.receiver.counters.received == 0
    finally:
        intruder.close()


def test_the_bridge_binds_the_address_that_routes_to_the_pcc():
    assert route_address(Endpoint("127.0.0.1", 9)) == "127.0.0.1"
    assert route_address(Endpoint("127.0.0.2", 9)).startswith("127.")


# ------------------------------------------------------------------ frame contents
def frame_telegram(k: int, **fields) -> bytes:
    """Sample k's telegram with some fields replaced, their validity bits left set."""
    frame = c.sensor_frame_from_measurements(measurements(k), sample_index=k, notch=8)
    frame = replace(frame, **fields)
    return c.encode_telegram(c.encode_sensor_frame(frame), sequence_counter=k, com_id=c.SENSOR_FRAME_COM_ID)


def test_non_finite_values_sent_as_valid_are_published_as_nan_and_counted(link, pcc, clock):
    (sample,) = deliver(
        link,
        pcc,
        clock,
        [frame_telegram(0, motor_velocity=(math.inf, 1.0, 2.0, 3.0), acceleration=-math.inf, pitch=math.nan)],
    )
    m = sample.measurements
    assert math.isnan(m.motor_velocity[0]) and math.isnan(m.acceleration) and math.isnan(m.pitch)
    assert m.motor_velocity[1] == 1.0 and m.radar_speed == measurements(0).radar_speed
    assert link.counters.non_finite_values == 3
    assert "3 non-finite values cleared" in link.status().message


@pytest.mark.parametrize("notch", [9, 255])
def test_an_out_of_range_notch_is_not_published(link, pcc, clock, notch):
    samples = deliver(link, pcc, clock, [telegram(0, notch=5), frame_telegram(1, notch=notch), telegram(2, notch=5)])
    assert [(s.notch, s.notch_changed) for s in samples] == [(5, True), (None, False), (5, False)]
    assert link.counters.out_of_range_notch == 1
    assert "1 out-of-range notches cleared" in link.status().message


def test_a_repeated_or_older_sample_index_is_dropped_and_counted(link, pcc, clock):
    later = 10 * PERIOD_NS  # newer sample times throughout: only the index is wrong
    datagrams = [
        frame_telegram(0),
        frame_telegram(1, sample_time_ns=later + 1),
        frame_telegram(2, sample_index=1, sample_time_ns=later + 2),
        frame_telegram(3, sample_index=0, sample_time_ns=later + 3),
        frame_telegram(4, sample_time_ns=later + 4),
    ]
    assert [s.sample_index for s in deliver(link, pcc, clock, datagrams)] == [0, 1, 4]
    assert link.counters.repeated_sample_index == 1 and link.counters.backwards_sample_index == 1
    message = link.status().message
    assert "1 repeated sample indices" in message and "1 backwards sample indices" in message


# ------------------------------------------------------------------ status words
def test_last_error_is_reported_only_in_the_window_of_the_error(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(0), corrupt_fcs(telegram(1)), telegram(2)], answer=True)
    assert link.status().values["last_error"] != ""
    deliver(link, pcc, clock, [telegram(3)], answer=True)
    status = link.status()
    assert status.state == "OK" and status.values["last_error"] == ""
    assert status.message == "1 samples, none unanswered"


def test_a_sample_replaced_before_its_command_is_unanswered(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(0), telegram(1)])
    status = link.status()
    assert link.counters.unanswered_samples == 1
    assert status.state == "WARN" and "1 unanswered samples" in status.message


def test_summary_counts_everything(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(0), telegram(0), corrupt_fcs(telegram(1)), telegram(2)])
    link.write_command(measurements(2).stamp_ns, [1.0] * 4, 0, 0)
    summary = link.summary()
    assert summary["receiver"]["received"] == 4 and summary["receiver"]["duplicates"] == 1
    assert summary["published"] == 2 and summary["commands_sent"] == 1 and summary["latency_s"]["count"] == 1


# ------------------------------------------------------------------ freshness
def test_freshness_follows_a_slow_pcc_clock():
    fresh = SampleFreshness(TIMEOUT_NS)
    # the PCC's clock runs 20 % slow: after 10 s its samples look 2 s late against the first one
    assert all(fresh.check(k * PERIOD_NS, int(k * PERIOD_NS * 1.25)) for k in range(10_000))


def test_freshness_measures_against_the_offset_before_a_stall():
    fresh = SampleFreshness(TIMEOUT_NS)
    for k in range(1000):
        assert fresh.check(k * PERIOD_NS, k * PERIOD_NS + 40_000)
    # the bridge stalls 300 ms: the backlog arrives at once
    now = 1300 * PERIOD_NS
    verdicts = [fresh.check(k * PERIOD_NS, now) for k in range(1000, 1300)]
    assert not any(verdicts[:200]) and all(verdicts[200:])  # 200: delayed 100 ms - 40 µs


def test_freshness_restarts_after_a_stale_stream_outlasts_the_timeout():
    fresh = SampleFreshness(TIMEOUT_NS)
    for k in range(100):
        fresh.check(10_000 * PERIOD_NS + k * PERIOD_NS, k * PERIOD_NS)
    # a PCC restarted with a new clock (stamps from 0) from a non-zero counter
    base = 100 * PERIOD_NS
    verdicts = [fresh.check(k * PERIOD_NS, base + k * PERIOD_NS) for k in range(300)]
    first = verdicts.index(True)
    assert not any(verdicts[:first]) and all(verdicts[first:]) and 100 <= first <= 102


# ------------------------------------------------------------------ addresses
@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("udp://localhost:17224", "'localhost' is not an IPv4 address"),
        ("udp://10.0.0.1:99999", "port 99999 is not in 1..65535"),
        ("udp://10.0.0.1:ab", "port 'ab' is not a number"),
        ("tcp://10.0.0.1:1", "is not udp://HOST:PORT"),
        ("", "is not udp://HOST:PORT"),
    ],
)
def test_bad_endpoint_is_one_line(text, words):
    with pytest.raises(LinkError, match=words) as error:
        Endpoint.parse(text, "--pcc")
    assert str(error.value).startswith("--pcc: ") and "\n" not in str(error.value)


def test_endpoint_defaults_to_the_pd_port():
    assert Endpoint.parse("udp://192.168.1.10", "x") == Endpoint("192.168.1.10", c.PD_UDP_PORT)
    assert Endpoint.parse("127.0.0.1:4000", "x").url == "udp://127.0.0.1:4000"


def test_port_in_use_is_one_line():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        with pytest.raises(LinkError, match=f"bridge address: cannot bind udp://127.0.0.1:{port}: "):
            open_udp(Endpoint("127.0.0.1", port), "bridge address")


def test_bad_link_config_is_refused():
    with pytest.raises(LinkError, match="timeout"):
        LinkConfig(local=Endpoint("127.0.0.1", 0), pcc=Endpoint("127.0.0.1", 1), period_ns=PERIOD_NS, timeout_ns=0)


# ------------------------------------------------------------------ loop stalls
def test_an_absence_from_the_socket_longer_than_a_period_is_a_stall_and_its_kind_is_told(link, pcc, clock):
    deliver(link, pcc, clock, [telegram(0)])
    clock.advance(PERIOD_NS // 2)  # short: not a stall
    receive(link, None)
    clock.advance(30 * PERIOD_NS)  # 30 ms away, and this thread hardly ran: descheduled
    receive(link, None)
    busy_until = time.thread_time_ns() + 3 * PERIOD_NS
    while time.thread_time_ns() < busy_until:  # 3 ms of this thread's own work, in 2 ms of the clock
        pass
    clock.advance(2 * PERIOD_NS)
    receive(link, None)
    summary = link.summary()
    assert summary["loop_stalls"] == 2 and summary["loop_stalls_descheduled"] == 1
    assert summary["loop_stall_max_s"] == pytest.approx(0.030) and summary["loop_stall_max_cpu_s"] < 0.015
    status = link.status()
    assert status.values["loop_stalls"] == "2" and "2 loop stalls (1 descheduled by the OS)" in status.message
    link.stop(lambda sample: None)  # a stop (and what it waits) is no stall
    assert link.summary()["loop_stalls"] == 2


# ---------------------------------------------------------------- content fuzz
FUZZ_VALUES = np.array([math.inf, -math.inf, math.nan, 0.0, -0.0, 1e308, -1e308, 5e-324, 1.0, -7.5, 123.0])


def assert_published_as_valid_only_if_valid(measurements: Measurements, notch: int | None) -> None:
    """Every value is finite or the invalid marker NaN; a notch is within the contract's range or absent."""
    values = np.concatenate(
        [
            measurements.motor_velocity,
            measurements.motor_torque,
            [measurements.radar_speed, measurements.acceleration, measurements.pitch, measurements.pitch_rate],
        ]
    )
    assert not np.isinf(values).any(), values
    assert notch is None or NOTCH_MIN <= notch <= NOTCH_MAX, notch


def fuzz_link():
    return TrdpPort(
        LinkConfig(local=Endpoint("127.0.0.1", 0), pcc=Endpoint("127.0.0.1", 9), period_ns=10**6, timeout_ns=10**15),
        clock=lambda: 0,
    )


def test_fuzz_every_validity_combination_with_random_field_values():
    rng = np.random.default_rng(21)
    link, sender = fuzz_link(), c.TelegramSender(c.SENSOR_FRAME_COM_ID)
    published = 0
    for k, validity in enumerate(range(c.VALID_ALL + 1)):  # all 8192 combinations of the 13 bits
        pick = FUZZ_VALUES[rng.integers(0, FUZZ_VALUES.size, 12)]
        frame = c.SensorFrame(
            sample_time_ns=k + 1,
            sample_index=k,
            motor_velocity=pick[:4],
            motor_torque=pick[4:8],
            radar_speed=pick[8],
            radar_time_ns=k,
            acceleration=pick[9],
            pitch=pick[10],
            pitch_rate=pick[11],
            validity=validity,
            notch=int(rng.integers(0, 256)),
        )
        assert_published_as_valid_only_if_valid(*c.measurements_from_sensor_frame(frame))
        sample = link.accept([(sender.encode(c.encode_sensor_frame(frame)), ("127.0.0.1", 9), k)])
        assert sample is not None
        assert_published_as_valid_only_if_valid(sample.measurements, sample.notch)
        published += 1
    counters = link.counters
    assert published == c.VALID_ALL + 1 and counters.non_finite_values > 0 and counters.out_of_range_notch > 0


def test_fuzz_random_datasets_and_datagrams():
    rng = np.random.default_rng(9)
    link, sender = fuzz_link(), c.TelegramSender(c.SENSOR_FRAME_COM_ID)
    for k in range(5000):
        dataset = bytearray(rng.integers(0, 256, c.SENSOR_FRAME_SIZE, dtype=np.uint8).tobytes())
        struct.pack_into(">QQ", dataset, 0, k + 1, k)  # growing sample time and index
        assert_published_as_valid_only_if_valid(*c.measurements_from_sensor_frame(c.decode_sensor_frame(dataset)))
        noise = rng.integers(0, 256, int(rng.integers(0, 1600)), dtype=np.uint8).tobytes()
        for datagram in (sender.encode(bytes(dataset)), noise):  # a well-framed random dataset; random bytes
            sample = link.accept([(datagram, ("127.0.0.1", 9), k)])
            if sample is not None:
                assert_published_as_valid_only_if_valid(sample.measurements, sample.notch)
