"""The real-time clock (loco_pcc.clock): fixed deadlines, stalls skip lost ticks; when the clock starts."""

from loco_pcc.clock import LINK_UP_PERIODS, LinkStart, TickSchedule

P = 1_000_000


def test_on_time_ticks_follow_the_fixed_schedule():
    schedule = TickSchedule(P, start_ns=5)
    assert [schedule.tick(5 + k * P + 300) for k in range(4)] == [5, 5 + P, 5 + 2 * P, 5 + 3 * P]
    assert schedule.overruns == schedule.skipped == 0 and schedule.ticks == 4 and schedule.next_ns == 5 + 4 * P


def test_a_late_tick_within_a_period_keeps_the_schedule():
    schedule = TickSchedule(P, start_ns=0)
    assert schedule.tick(P - 1) == 0 and schedule.tick(P + 10) == P and schedule.overruns == 0


def test_a_stall_skips_the_lost_ticks_and_keeps_the_phase():
    schedule = TickSchedule(P, start_ns=0)
    schedule.tick(0)
    assert schedule.tick(int(3.5 * P)) == 3 * P  # ticks 1 and 2 are lost, not run in a burst
    assert schedule.overruns == 1 and schedule.skipped == 2 and schedule.next_ns == 4 * P
    assert schedule.ticks == 2


def test_the_link_is_up_after_enough_answers_in_a_row_within_a_period():
    period = 1_000_000
    link = LinkStart(period, timeout_ns=10**9)
    now = 0
    for latency in [5 * period] + [period // 2] * (LINK_UP_PERIODS - 1) + [period + 1]:  # slow first, one late
        link.sent(now)
        now += latency
        assert not link.answered(latency, now)
    for i in range(LINK_UP_PERIODS):  # the streak starts again after the late one
        link.sent(now)
        now += period
        assert link.answered(period, now) == (i == LINK_UP_PERIODS - 1)
    assert link.summary() == {"lockstep_samples": 2 * LINK_UP_PERIODS + 1, "link_up": True, "duration_s": now * 1e-9}
    assert link.give_up_ns() == 10**9


def test_a_link_that_never_answers_in_time_is_reported_down():
    link = LinkStart(1_000_000, timeout_ns=10**9)
    link.sent(5)
    assert not link.answered(2_000_000, 2_000_005)
    assert link.summary() == {"lockstep_samples": 1, "link_up": False, "duration_s": None}
    assert link.give_up_ns() == 5 + 10**9
