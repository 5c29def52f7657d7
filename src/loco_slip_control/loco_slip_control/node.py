"""loco_slip_control node: one torque command per estimate.

    python -m loco_slip_control.node --ros-args --params-file config/loco_slip_control.yaml

Subscribes `estimate`, `motor_feedback` and `notch` (latched); for each estimate, once the
motor_feedback frame with the same stamp has arrived (loco_slip_control.pairing; either may
come first), calls the controller core and publishes `torque_command` echoing that stamp. A
scenario without an estimator (`estimator: none`, the seed's open loop of Section 3.8) has no
`estimate`: each frame is then stepped alone with an empty estimate, as the offline loop does. It
fires on incoming samples, never on its own timer, so it behaves the same against the
simulator and a real PCC. The core is built from the scenario as the offline loop builds it
(loco_slip_control.controller.build_controller); the scenario comes from `scenario_file` or
the latched `scenario` topic. Until a notch arrives the notch is 0 (idle).
"""

from __future__ import annotations

import sys
from typing import Any

from loco_core import messages as m
from loco_core.realtime import freeze_startup_heap
from loco_core.signals import Estimate
from loco_ros import node_helpers as rc
from loco_bag.cdr import to_cdr, wire_types
from loco_ros.process import main as process_main
from loco_slip_control.controller import build_controller
from loco_slip_control.pairing import StampPairing

NODE_NAME = "loco_slip_control"
KEEP_PENDING = 1000
"""Unmatched estimates/frames kept by stamp (1 s at 1 kHz); older ones are dropped."""


class ControllerNode(rc.Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        self.scenario_file, self.wait_for, self.start_timeout = rc.declare_startup(self, "`torque_command`")
        self.counter = rc.Counter()
        self.controller: Any = None
        self.pairing = StampPairing(keep=KEEP_PENDING)
        self.notch = 0
        self.processed = 0
        self.last_msg: Any = None

    def start(self) -> None:
        rc.with_scenario(self, self.scenario_file, self.start_timeout, self._configure)

    def _configure(self, scenario) -> None:
        self.controller = build_controller(scenario, scenario.parameters())
        self.estimated = scenario.estimator["kind"] != "none"
        raw = rc.publisher(self, "loco_msgs/msg/TorqueCommand", "torque_command")
        self.publish = self.counter.wrap(raw, "torque_command")
        rc.when_subscribed(self, [raw], self.wait_for, self._subscribe, self.start_timeout, "`torque_command`")

    def _subscribe(self) -> None:
        freeze_startup_heap()
        pairing = self.pairing
        rc.subscription(self, "loco_msgs/msg/NotchCommand", "notch", self._on_notch)
        if not self.estimated:
            rc.stream_subscription(
                self,
                "sensor_msgs/msg/JointState",
                "motor_feedback",
                lambda msg: self._step(Estimate(stamp_ns=m.stamp_of(msg)), msg),
            )
            self.get_logger().info("running the controller on motor feedback alone (the scenario has no estimator)")
            return
        rc.stream_subscription(
            self,
            "sensor_msgs/msg/JointState",
            "motor_feedback",
            lambda msg: self._command(pairing.add_frame(m.stamp_of(msg), msg)),
        )
        rc.stream_subscription(
            self,
            "loco_msgs/msg/AdhesionEstimate",
            "estimate",
            lambda msg: self._command(pairing.add_estimate(m.stamp_of(msg), msg)),
        )
        self.get_logger().info("running the slip controller")

    def _on_notch(self, msg: Any) -> None:
        self.notch = int(msg.notch)  # an out-of-range one is refused by the core (the last valid holds)

    def _command(self, pair: tuple[Any, Any] | None) -> None:
        if pair is None:
            return
        estimate_msg, frame = pair
        self._step(m.estimate_from_msg(estimate_msg), frame)

    def _step(self, estimate: Estimate, frame: Any) -> None:
        velocity, effort = m.motor_feedback_arrays(frame)
        command = self.controller.step(estimate, velocity, effort, self.notch)
        self.last_msg = m.torque_command_msg(wire_types, command, reuse=self.last_msg)
        self.publish(to_cdr(self.last_msg))
        self.processed += 1

    def finish(self) -> None:
        rc.report_line(
            {
                "node": NODE_NAME,
                "event": "stopped",
                "processed": self.processed,
                "dropped": self.pairing.dropped,
                "published": dict(self.counter.counts),
            }
        )


def main() -> int:
    return process_main(NODE_NAME, ControllerNode)


if __name__ == "__main__":
    sys.exit(main())
