"""loco_sim node: the simulator (or a recorded bag, `replay_bag`) standing in for the PCC.

    python -m loco_sim.node --ros-args --params-file config/loco_sim.yaml -p scenario:=config/scenarios/sec5_6.yaml

Publishes per period, in this order: `notch` (latched) when it changes, radar/ground_speed
(when the radar sampled), imu, motor_feedback (the PCC tick), sim/ground_truth, /clock at
`clock_rate_hz`, sim/status every `status_every` periods; `scenario` (latched) once.
With `truth_bag` set, the ground truth is written to that rosbag2 when the run ends (or the
node stops) instead of being published (loco_sim.truth_log): off the PCC-rate DDS path.
Subscribes torque_command; the PCC supervisor (loco_sim.pcc) decides what is applied. The
node converts: the simulated PCC is loco_sim.sources.StandIn (a loco_sim.port.SimPort and its
frames), driven by loco_pcc.PccLoop. Timing modes: docs/interfaces.md.
"""

from __future__ import annotations

import sys
import time
from functools import partial
from typing import Any

from rclpy.clock import Clock, ClockType

from loco_core import messages as m
from loco_core.realtime import freeze_startup_heap
from loco_core.signals import TIMING_CODES
from loco_core.topics import BY_NAME
from loco_ros import node_helpers as rc
from loco_ros.node_helpers import rclpy_types
from loco_ros.process import main as process_main
from loco_pcc.clock import LINK_START_TIMEOUT_S
from loco_pcc.loop import PccLoop
from loco_sim.faults import SensorFault
from loco_sim.node_parameters import SIM_PARAMETERS
from loco_sim.sources import Frame, StandIn

NODE_NAME = "loco_sim"
OUTPUTS = (
    "scenario",
    "notch",
    "/clock",
    "radar/ground_speed",
    "imu",
    "motor_feedback",
    "sim/ground_truth",
    "sim/status",
)
STEADY = partial(Clock, clock_type=ClockType.STEADY_TIME)


class SimNode(rc.Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        p = rc.declare_all(self, SIM_PARAMETERS)
        self.mode, self.wait_for, self.start_timeout = p["timing_mode"], p["wait_for_subscribers"], p["start_timeout_s"]
        self.spin_wait, self.status_every, replay = p["spin_wait"], p["status_every"], p["replay_bag"]
        if self.get_parameter("use_sim_time").value:
            raise rc.NodeError("parameter use_sim_time: must be false on loco_sim (it is the /clock source)")
        fault = SensorFault(p["fault"], p["fault_start_s"], p["fault_end_s"])
        self.stand_in = StandIn(
            None if replay else rc.existing_file(p["scenario"], "scenario"),
            replay,
            fault,
            p["truth_bag"],
            watchdog_periods=p["fallback_periods"],
            fallback_ramp_s=p["fallback_ramp_s"],
        )
        self.pcc, self.timing_code = self.stand_in.pcc, TIMING_CODES["replay" if replay else self.mode]
        self.loop = PccLoop(
            self.stand_in.port,
            self._publish_period,
            realtime=self.mode == "realtime",
            period_ns=self.pcc.config.period_ns,
            prepare=self.stand_in.frames,
            end=self._finish_run,
            clock_started=self._clock_started,
        )
        self.clock_every = max(1, int(round(self.stand_in.scenario.pcc_rate_hz / p["clock_rate_hz"])))
        self.counter = rc.Counter()
        self.raw_pub = {topic: rc.publisher(self, BY_NAME[topic].type, topic) for topic in OUTPUTS}
        self.pub = {topic: self.counter.wrap(pub, topic) for topic, pub in self.raw_pub.items()}
        self.command_sub = rc.stream_subscription(
            self, "loco_msgs/msg/TorqueCommand", "torque_command", self._on_command
        )
        self.current_stamp: int | None = None
        self.started = self.done = False
        self.wall_started_ns = self.wall_finished_ns = 0

    # ------------------------------------------------------------ start-up
    def start(self) -> None:
        # The scenario goes out first (latched): the estimator and controller build their cores
        # from it, and only then subscribe to the sensors the sim waits for.
        self.pub["scenario"](rclpy_types("std_msgs/msg/String")(data=self.stand_in.text))

        rc.wait_then(
            self,
            lambda: (
                self.command_sub.get_publisher_count() >= min(self.wait_for, 1)
                and self.raw_pub["motor_feedback"].get_subscription_count() >= self.wait_for
            ),
            self._begin,
            self.start_timeout,
            f"{self.wait_for} motor_feedback subscribers and a torque_command publisher",
        )

    def _begin(self) -> None:
        freeze_startup_heap()
        self.started = True
        self.wall_started_ns = time.perf_counter_ns()
        self.get_logger().info(
            f"graph connected; {self.mode} run of {self.stand_in.scenario.name}, {self.stand_in.periods} periods"
        )
        self.loop.start()
        if self.mode == "realtime":  # lock-step until the link is up, or LINK_START_TIMEOUT_S (loco_pcc.loop)
            self.link_timer = self.create_timer(LINK_START_TIMEOUT_S, self.loop.tick, clock=STEADY())

    # ------------------------------------------------------------ commands and ticks
    def _on_command(self, msg: Any) -> None:
        self.loop.command(m.stamp_of(msg), msg.torque_setpoint)

    def _clock_started(self) -> None:
        """Realtime: the loop's clock runs (loco_pcc.loop). With spin_wait, the process's bus spin-waits for each
        tick (rc.call_at, its DDS writes and recording done in the wait); else a steady 1-period timer ticks."""
        self.link_timer.cancel()
        if self.spin_wait and rc.has_bus(self):
            self.loop.tick_with(partial(rc.call_at, self))
        else:
            self.timer = self.create_timer(self.pcc.config.period_ns * 1e-9, self.loop.tick, clock=STEADY())

    # ------------------------------------------------------------ publishing
    def _publish_period(self, frame: Frame, timed: bool) -> None:
        """A period's samples; `timed`: its latency counts (not before the realtime clock starts: no deadline)."""
        if frame.notch is not None:
            self.pub["notch"](frame.notch)
        for topic, data in frame.messages:  # the estimator's inputs first, ground truth last
            if topic == "motor_feedback" and timed:
                self.pcc.sample_sent(frame.stamp_ns, time.perf_counter_ns())
            self.pub[topic](data)
        k = self.pcc.counters.periods
        if k % self.clock_every == 0:
            self.pub["/clock"](m.clock_msg(rclpy_types, frame.stamp_ns))
        self.current_stamp = frame.stamp_ns
        if k % self.status_every == 0:
            self._publish_status(frame.stamp_ns)
        outcome = self.stand_in.port.outcome  # of the period this frame follows
        if outcome is not None and outcome.entered_fallback:
            self.get_logger().warn(
                f"period {k - 1}: no valid torque command for {self.pcc.misses_in_row} "
                "periods: fallback torque (ramp to zero)"
            )
        elif outcome is not None and outcome.resumed:
            self.get_logger().info(f"period {k - 1}: valid commands resumed: fallback ends")

    def _publish_status(self, stamp_ns: int) -> None:
        self.pub["sim/status"](m.sim_status_msg(rclpy_types, stamp_ns, self.timing_code, **self.pcc.status_fields()))

    # ------------------------------------------------------------ the end
    def _finish_run(self) -> None:
        self.done = True
        self.wall_finished_ns = time.perf_counter_ns()
        self._publish_status(self.current_stamp or 0)
        for timer in ("timer", "link_timer"):
            if hasattr(self, timer):
                getattr(self, timer).cancel()
        self.get_logger().info(f"finished {self.pcc.counters.periods} periods in {self.summary()['wall_s']:.2f} s")
        self._write_truth()
        rc.report_line({"node": NODE_NAME, "event": "finished", **self.summary()})

    def _write_truth(self) -> None:
        count = self.stand_in.write_truth()
        if count is not None:
            self.get_logger().info(f"ground truth: {count} periods written to {self.stand_in.truth_bag}")

    def summary(self) -> dict[str, Any]:
        end = self.wall_finished_ns or time.perf_counter_ns()
        wall = (end - self.wall_started_ns) * 1e-9 if self.started else 0.0
        periods = self.pcc.counters.periods
        return {
            **self.pcc.summary(),
            "mode": self.mode,
            "replay": self.timing_code == TIMING_CODES["replay"],
            "wall_s": wall,
            "periods_per_s": periods / wall if wall > 0 else None,
            **self.loop.summary(),
            "published": dict(self.counter.counts),
        }

    def finish(self) -> None:
        self._write_truth()
        extra = self.summary() if not self.done else {"published": dict(self.counter.counts)}
        rc.report_line({"node": NODE_NAME, "event": "stopped", **extra})


def main() -> int:
    return process_main(NODE_NAME, SimNode)


if __name__ == "__main__":
    sys.exit(main())
