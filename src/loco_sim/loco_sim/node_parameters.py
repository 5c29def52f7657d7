"""The sim node's ROS parameters (loco_sim.node declares them), ROS-free: name -> (default, description with
units, range or choices). config/loco_sim.yaml sets them; docs/interfaces.md says what the timing modes do."""

from __future__ import annotations

from typing import Any

from loco_sim.faults import FAULT_KINDS
from loco_sim.pcc import DEFAULT_FALLBACK_RAMP_S, DEFAULT_WATCHDOG_PERIODS

TIMING_MODES = ("lockstep", "realtime")

SIM_PARAMETERS: dict[str, tuple[Any, str, dict[str, Any]]] = {
    "scenario": (
        "",
        "scenario file (YAML, config/scenarios/); the single source of scenario facts: rates, duration, seed, "
        "noise, notch and adhesion schedules",
        {},
    ),
    "timing_mode": (
        "lockstep",
        "lockstep: advance when the command stamped k arrived; realtime: advance on a wall-clock PCC timer with "
        "the latest command",
        {"choices": TIMING_MODES},
    ),
    "replay_bag": ("", "rosbag2 directory to republish instead of simulating (empty: simulate)", {}),
    "wait_for_subscribers": (
        2,
        "matched motor_feedback subscribers (and >= 1 torque_command publisher) required before period 0 is "
        "published, count",
        {"minimum": 0, "maximum": 100},
    ),
    "start_timeout_s": (
        60.0,
        "give up when the graph is not connected after this long, s",
        {"minimum": 0.1, "maximum": 3600.0},
    ),
    "fallback_periods": (
        DEFAULT_WATCHDOG_PERIODS,
        "consecutive periods without a valid command before the fallback torque applies, periods",
        {"minimum": 1, "maximum": 100000},
    ),
    "fallback_ramp_s": (
        DEFAULT_FALLBACK_RAMP_S,
        "fallback: time to ramp the torque from the last applied value to zero, s",
        {"minimum": 0.0, "maximum": 60.0},
    ),
    "clock_rate_hz": (
        100.0,
        "/clock publish rate, Hz (at most the PCC rate; every node stamps from its inputs, so /clock only drives "
        "node time)",
        {"minimum": 0.1, "maximum": 1.0e6},
    ),
    "spin_wait": (
        True,
        "realtime: spin-wait for each tick in the process's loop (loco_ros.intra) instead of sleeping until a "
        "timer (no wake-up latency; costs a core)",
        {},
    ),
    "status_every": (10, "publish sim/status every this many periods, periods", {"minimum": 1, "maximum": 1000000}),
    "fault": ("none", "sensor fault switch for tests (mock hardware, loco_sim.faults)", {"choices": FAULT_KINDS}),
    "fault_start_s": (0.0, "fault window start, s (simulation time)", {"minimum": 0.0}),
    "fault_end_s": (0.0, "fault window end, s (simulation time)", {"minimum": 0.0}),
    "truth_bag": (
        "",
        "rosbag2 directory (new) to write the ground truth into at the end of the run instead of publishing "
        "sim/ground_truth (empty: publish)",
        {},
    ),
}
