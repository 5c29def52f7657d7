"""The real-time tick schedule (loco_sim.pacing): fixed deadlines, stalls skip lost ticks."""

from loco_sim.pacing import TickSchedule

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
    assert schedule.tick(int(3.5 * P)) == 3 * P           # ticks 1 and 2 are lost, not run in a burst
    assert schedule.overruns == 1 and schedule.skipped == 2 and schedule.next_ns == 4 * P
    assert schedule.ticks == 2
