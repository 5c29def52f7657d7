"""loco_estimator node: one estimate per motor_feedback frame (the PCC tick).

    python -m loco_estimator.node --ros-args --params-file config/loco_estimator.yaml

Subscribes motor_feedback, radar/ground_speed, imu; publishes `estimate` (and
`estimate/full` when both estimators run), stamped with the frame's stamp. The cores are
built from the scenario exactly as the offline loop builds them (loco_estimator.factory);
the scenario comes from `scenario_file` or the latched `scenario` topic. Which radar and IMU
samples go with each frame is loco_estimator.sync's business (`sync`: stamp | latest).
"""

from __future__ import annotations

import sys
from typing import Any

from loco_core import messages as m
from loco_core.realtime import freeze_startup_heap
from loco_estimator.factory import build_estimators
from loco_estimator.sync import SYNC_MODES, InputSync
from loco_ros import node_helpers as rc
from loco_bag.cdr import to_cdr, wire_types
from loco_ros.process import main as process_main

NODE_NAME = "loco_estimator"
KINDS = ("scenario", "simplified", "full", "both")
KEEP_SAMPLES = 1000
"""Samples kept per input while frames wait (1 s at 1 kHz)."""


class EstimatorNode(rc.Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        self.scenario_file, self.wait_for, self.start_timeout = rc.declare_startup(self, "`estimate`")
        self.kind = rc.declare(
            self,
            "estimator_kind",
            "scenario",
            "which estimator runs: the scenario's estimator.kind, or simplified/full/both",
            choices=KINDS,
        )
        self.radar_timeout_s = rc.declare(
            self, "radar_timeout_s", 0.1, "radar older than this is stale (RADAR_STALE), s", minimum=0.0, maximum=60.0
        )
        self.sync_mode = rc.declare(
            self,
            "sync",
            "stamp",
            "stamp: wait for the IMU/radar samples of each "
            "frame (lock-step, deterministic); latest: use what has arrived (real time)",
            choices=SYNC_MODES,
        )
        self.counter = rc.Counter()
        self.cores: dict[str, Any] = {}
        self.processed = 0
        self.last_msgs: dict[str, Any] = {}

    def start(self) -> None:
        rc.with_scenario(self, self.scenario_file, self.start_timeout, self._configure)

    def _configure(self, scenario) -> None:
        kind = scenario.estimator["kind"] if self.kind == "scenario" else self.kind
        if kind == "none":
            raise rc.NodeError(
                f"{scenario.source}: estimator.kind is 'none': nothing to run "
                "(set estimator_kind or choose a scenario with an estimator)"
            )
        self.cores = build_estimators(scenario, scenario.parameters(), kind=kind, radar_timeout_s=self.radar_timeout_s)
        self.g = scenario.parameters().environment.g
        self.sync = InputSync(
            self.sync_mode,
            period_ns=int(round(1e9 / scenario.pcc_rate_hz)),
            radar_every=max(1, int(round(scenario.pcc_rate_hz / scenario.radar_rate_hz))),
            keep=KEEP_SAMPLES,
        )
        self.pubs = []
        for i, name in enumerate(self.cores):
            topic = "estimate" if i == 0 else f"estimate/{name}"
            pub = rc.publisher(self, "loco_msgs/msg/AdhesionEstimate", topic)
            self.pubs.append((name, pub, self.counter.wrap(pub, topic)))
        # The controller reads `estimate` alone; `estimate/full` has the other readers (the recorder) only.
        primary, *others = [p for _, p, _ in self.pubs]

        def ready() -> bool:
            return primary.get_subscription_count() >= self.wait_for and all(
                p.get_subscription_count() >= self.wait_for - 1 for p in others
            )

        rc.wait_then(
            self,
            ready,
            self._subscribe,
            self.start_timeout,
            f"{self.wait_for} `estimate` subscribers ({self.wait_for - 1} on the others)",
        )

    def _subscribe(self) -> None:
        freeze_startup_heap()
        sync = self.sync
        rc.stream_subscription(
            self,
            "geometry_msgs/msg/TwistWithCovarianceStamped",
            "radar/ground_speed",
            lambda msg: self._estimate(sync.add_radar(m.stamp_of(msg), msg)),
        )
        rc.stream_subscription(
            self, "sensor_msgs/msg/Imu", "imu", lambda msg: self._estimate(sync.add_imu(m.stamp_of(msg), msg))
        )
        rc.stream_subscription(
            self,
            "sensor_msgs/msg/JointState",
            "motor_feedback",
            lambda msg: self._estimate(sync.add_frame(m.stamp_of(msg), msg)),
        )
        self.get_logger().info(f"running {', '.join(self.cores)} estimator(s), sync={self.sync_mode}")

    def _estimate(self, ready) -> None:
        for frame, radar, imu in ready:
            meas = m.measurements_from_msgs(frame, radar, imu, self.g)
            for name, _, publish in self.pubs:
                estimate = self.cores[name].step(meas)
                self.last_msgs[name] = m.estimate_msg(wire_types, estimate, name, reuse=self.last_msgs.get(name))
                publish(to_cdr(self.last_msgs[name]))
            self.processed += 1

    def finish(self) -> None:
        sync = getattr(self, "sync", None)
        rc.report_line(
            {
                "node": NODE_NAME,
                "event": "stopped",
                "processed": self.processed,
                "waiting_frames": sync.waiting if sync else 0,
                "dropped_frames": sync.dropped_frames if sync else 0,
                "published": dict(self.counter.counts),
            }
        )


def main() -> int:
    return process_main(NODE_NAME, EstimatorNode)


if __name__ == "__main__":
    sys.exit(main())
