"""`loco bench realtime` reports each target as min / median / max and judges it by its worst run."""

from __future__ import annotations

from loco_bench.realtime import (
    TARGETS,
    _judge,
    _reference_work,
    reference_workload_us,
    scheduling_gaps,
    scheduling_gaps_in_pairs,
    sleeping_udp_floor,
)


def test_a_target_is_met_only_when_every_run_meets_it():
    upper = _judge("misses", "realtime_deadline_miss_rate", [0.0005, 0.0002, 0.002])
    assert (upper["min"], upper["median"], upper["max"]) == (0.0002, 0.0005, 0.002)
    assert upper["met_by_every_run"] is False  # the worst run (0.2 %) misses 0.1 %
    assert _judge("misses", "realtime_deadline_miss_rate", [0.0005, 0.001])["met_by_every_run"] is True
    lower = _judge("rate", "lockstep_composed_periods_per_s", [3100.0, 2900.0, 3500.0])
    assert lower["met_by_every_run"] is False  # a lower bound: the slowest run counts
    assert lower["target"] == ">= 3000.0"


def test_every_target_of_the_issue_has_a_bound():
    assert set(TARGETS) == {
        "realtime_deadline_miss_rate",
        "realtime_fallback_periods",
        "realtime_latency_p99_s",
        "lockstep_composed_periods_per_s",
        "lockstep_process_per_node_periods_per_s",
        "offline_realtime_factor",
        "seed_controller_step_median_us",
        "realtime_cpu_of_period",
    }


def test_scheduling_gaps_counts_only_long_gaps():
    gaps = scheduling_gaps(0.05)
    assert gaps["duration_s"] == 0.05
    assert 0 <= gaps["gaps_over_1ms"] <= gaps["gaps_over_0.5ms"]
    assert gaps["max_gap_s"] == 0.0 or gaps["max_gap_s"] > 0.0005


def test_the_reference_workload_is_fixed_work_timed():
    assert _reference_work(4) == 0.0 + 1.0 * 1.0 + 2.0 * 2.0**0.5 + 3.0 * 3.0**0.5  # the same work every time
    cost = reference_workload_us(iterations=200, chunks=3)
    assert 0.0 < cost < 1000.0  # µs per iteration: a handful of small operations


def test_the_two_process_floor_reports_both_processes():
    pair = scheduling_gaps_in_pairs(0.05)
    assert len(pair) == 2
    for gaps in pair:
        assert gaps["duration_s"] == 0.05
        assert 0 <= gaps["gaps_over_1ms"] <= gaps["gaps_over_0.5ms"]


def test_the_sleeping_floor_counts_every_period_once():
    floor = sleeping_udp_floor(0.2)
    assert floor["periods"] == 200 and 0 <= floor["misses"] == floor["late_answers"] + floor["lost_wakeups"] <= 200
    # blocking, not spinning: each side's CPU is a fraction of the wall time it ran
    assert 0.0 < floor["cpu_per_period_of_period"]["sleeper"] < 1.0
    assert 0.0 <= floor["cpu_per_period_of_period"]["echo"] < 1.0


def test_graph_processes_report_their_cpu_per_period():
    from loco_bench.graph import cpu_per_period

    result = {
        "nodes": {
            "loco_container": [
                {"event": "cpu", "nodes": ["a", "b"], "cpu_s": 2.0, "spin_wall_s": 8.0},
                {"event": "stopped"},
            ],
            "loco_recorder": [{"event": "stopped"}],
        }
    }
    figures = cpu_per_period(result, 4000, 1e-3)
    assert figures == {"loco_container": {"cpu_s": 2.0, "per_period_s": 5e-4, "of_period": 0.5, "of_wall": 0.25}}
