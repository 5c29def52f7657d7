"""loco_slip_control node: one torque command per estimate.

    python -m loco_slip_control.node --ros-args --params-file config/loco_slip_control.yaml

Subscribes `estimate`, `motor_feedback` and `notch` (latched); for each estimate, once the
motor_feedback frame with the same stamp has arrived (either may come first), calls the
controller core and publishes `torque_command` echoing that stamp. It fires on incoming
samples, never on its own timer, so it behaves the same against the simulator and a real
PCC. The core is built from the scenario as the offline loop builds it
(loco_cli.closed_loop.build_controller); the scenario comes from `scenario_file` or, when
that is empty, from the latched `scenario` topic. Until a notch arrives the notch is 0 (idle).
"""

from __future__ import annotations

import sys
from typing import Any


from loco_cli import ros_common as rc
from loco_core import messages as m

NODE_NAME = "loco_slip_control"
KEEP_PENDING = 1000
"""Unmatched estimates/frames kept by stamp (1 s at 1 kHz); older ones are dropped."""


class ControllerNode(rc.Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        d = rc.declare
        self.scenario_file = d(self, "scenario_file", "", "scenario file; empty = take the scenario text from "
                               "the latched `scenario` topic")
        self.wait_for = d(self, "wait_for_subscribers", 0, "matched `torque_command` subscribers required "
                          "before subscribing to the inputs, count", minimum=0, maximum=100)
        self.start_timeout = d(self, "start_timeout_s", 60.0, "give up waiting for the scenario or the "
                               "subscribers after this long, s", minimum=0.1, maximum=3600.0)
        d(self, "executor", rc.DEFAULT_EXECUTOR, "rclpy executor of this process", choices=rc.EXECUTORS)
        self.counter = rc.Counter()
        self.controller: Any = None
        self.notch = 0
        self.feedback: dict[int, Any] = {}
        self.estimates: dict[int, Any] = {}
        self.processed = 0
        self.last_msg: Any = None
        if self.scenario_file:
            path = rc.existing_file(self.scenario_file, "scenario_file")
            self._configure(path.read_text(), str(path))

    def start(self) -> None:
        if self.controller is None:
            rc.subscription(self, "std_msgs/msg/String", "scenario", self._on_scenario)
            rc.wait_then(self, lambda: self.controller is not None, lambda: None, self.start_timeout,
                         "the latched `scenario` topic")

    def _on_scenario(self, msg: Any) -> None:
        if self.controller is None:
            self._configure(msg.data, "scenario topic")

    def _configure(self, text: str, source: str) -> None:
        from loco_cli.closed_loop import build_controller
        from loco_core.scenario import scenario_from_text

        scenario = scenario_from_text(text, source)
        self.controller = build_controller(scenario, scenario.parameters())
        raw = rc.publisher(self, "loco_msgs/msg/TorqueCommand", "torque_command")
        self.publish = self.counter.wrap(raw, "torque_command")
        rc.wait_then(self, lambda: raw.get_subscription_count() >= self.wait_for, self._subscribe,
                     self.start_timeout, f"{self.wait_for} `torque_command` subscribers")

    def _subscribe(self) -> None:
        rc.freeze_startup_heap()
        rc.subscription(self, "loco_msgs/msg/NotchCommand", "notch", self._on_notch)
        rc.stream_subscription(self, "sensor_msgs/msg/JointState", "motor_feedback", self._on_feedback)
        rc.stream_subscription(self, "loco_msgs/msg/AdhesionEstimate", "estimate", self._on_estimate)
        self.get_logger().info("running the slip controller")

    def _on_notch(self, msg: Any) -> None:
        self.notch = int(msg.notch)        # out-of-range values are clamped by the core

    def _on_feedback(self, msg: Any) -> None:
        stamp = m.stamp_of(msg)
        if stamp in self.estimates:
            self._command(self.estimates.pop(stamp), msg)
        else:
            self.feedback[stamp] = msg
            _bound(self.feedback)

    def _on_estimate(self, msg: Any) -> None:
        stamp = m.stamp_of(msg)
        frame = self.feedback.pop(stamp, None)
        if frame is None:
            self.estimates[stamp] = msg
            _bound(self.estimates)
        else:
            self._command(msg, frame)

    def _command(self, estimate_msg: Any, frame: Any) -> None:
        estimate = m.estimate_from_msg(estimate_msg)
        velocity, effort = m.motor_feedback_arrays(frame)
        command = self.controller.step(estimate, velocity, effort, self.notch)
        self.last_msg = m.torque_command_msg(rc.wire_types, command, reuse=self.last_msg)
        self.publish(rc.to_cdr(self.last_msg))
        self.processed += 1
        for old in [s for s in self.feedback if s < estimate.stamp_ns]:
            del self.feedback[old]

    def finish(self) -> None:
        rc.report_line({"node": NODE_NAME, "event": "stopped", "processed": self.processed,
                        "published": dict(self.counter.counts)})


def _bound(pending: dict[int, Any]) -> None:
    while len(pending) > KEEP_PENDING:
        del pending[min(pending)]


def main() -> int:
    return rc.main(NODE_NAME, ControllerNode)


if __name__ == "__main__":
    sys.exit(main())
