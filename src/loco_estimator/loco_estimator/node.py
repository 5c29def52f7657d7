"""loco_estimator node: one estimate per motor_feedback frame (the PCC tick).

    python -m loco_estimator.node --ros-args --params-file config/loco_estimator.yaml

Subscribes motor_feedback, radar/ground_speed, imu; publishes `estimate` (and
`estimate/full` when both estimators run), stamped with the frame's stamp. The
estimator cores (loco_estimator.simplified/full) are built from the scenario exactly
as the offline loop builds them (loco_cli.closed_loop.estimator_parameters: the same
seeded model error); the scenario comes from the `scenario_file` parameter or, when
that is empty, from the latched `scenario` topic of the PCC/sim.

Input synchronisation (`sync`):
- `stamp` (lock-step): frame k is processed only once the IMU sample stamped k has
  arrived and, when a radar sample is due at k (scenario radar rate), the radar sample
  stamped k: DDS gives no ordering across topics, and this makes the result equal to
  the offline loop.
- `latest` (real time, real PCC): frame k is processed at once with the latest radar and
  IMU samples received. Stale or invalid inputs are flagged by the core (RADAR_STALE,
  RADAR_INVALID, IMU_INVALID, MOTOR_INVALID).
"""

from __future__ import annotations

import sys
from collections import deque
from typing import Any

from loco_cli import ros_common as rc
from loco_core import messages as m

NODE_NAME = "loco_estimator"
KINDS = ("scenario", "simplified", "full", "both")
SYNC_MODES = ("stamp", "latest")
KEEP_SAMPLES = 1000
"""IMU samples kept by stamp while frames wait (1 s at 1 kHz)."""


def build_cores(scenario, kind: str, radar_timeout_s: float) -> dict[str, Any]:
    """{'simplified'|'full': core} in publishing order (the first publishes on `estimate`)."""
    from loco_cli.closed_loop import build_estimators

    kind = scenario.estimator["kind"] if kind == "scenario" else kind
    if kind == "none":
        raise rc.NodeError(f"{scenario.source}: estimator.kind is 'none': nothing to run "
                           "(set estimator_kind or choose a scenario with an estimator)")
    return build_estimators(scenario, scenario.parameters(), kind=kind, radar_timeout_s=radar_timeout_s)


class EstimatorNode(rc.Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        d = rc.declare
        self.scenario_file = d(self, "scenario_file", "", "scenario file; empty = take the scenario text from "
                               "the latched `scenario` topic")
        self.kind = d(self, "estimator_kind", "scenario", "which estimator runs: the scenario's "
                      "estimator.kind, or simplified/full/both", choices=KINDS)
        self.radar_timeout_s = d(self, "radar_timeout_s", 0.1, "radar older than this is stale "
                                 "(RADAR_STALE), s", minimum=0.0, maximum=60.0)
        self.sync = d(self, "sync", "stamp", "stamp: wait for the IMU/radar samples of each frame "
                      "(lock-step, deterministic); latest: use what has arrived (real time)", choices=SYNC_MODES)
        self.wait_for = d(self, "wait_for_subscribers", 0, "matched `estimate` subscribers required before "
                          "subscribing to the sensors, count", minimum=0, maximum=100)
        self.start_timeout = d(self, "start_timeout_s", 60.0, "give up waiting for the scenario or the "
                               "subscribers after this long, s", minimum=0.1, maximum=3600.0)
        d(self, "executor", rc.DEFAULT_EXECUTOR, "rclpy executor of this process", choices=rc.EXECUTORS)
        self.counter = rc.Counter()
        self.cores: dict[str, Any] = {}
        self.frames: deque[Any] = deque()
        self.imu_by_stamp: dict[int, Any] = {}
        self.latest_imu: Any = None
        self.latest_radar: Any = None
        self.radar_stamps: deque[int] = deque(maxlen=KEEP_SAMPLES)
        self.radar_history: deque[Any] = deque(maxlen=KEEP_SAMPLES)
        self.processed = 0
        self.last_msgs: dict[str, Any] = {}
        self._scenario_sub = None
        if self.scenario_file:
            path = rc.existing_file(self.scenario_file, "scenario_file")
            self._configure(path.read_text(), str(path))

    def start(self) -> None:
        if not self.cores:
            self._scenario_sub = rc.subscription(self, "std_msgs/msg/String", "scenario", self._on_scenario)
            rc.wait_then(self, lambda: bool(self.cores), lambda: None, self.start_timeout,
                         "the latched `scenario` topic")

    def _on_scenario(self, msg: Any) -> None:
        if not self.cores:
            self._configure(msg.data, "scenario topic")

    def _configure(self, text: str, source: str) -> None:
        from loco_core.scenario import scenario_from_text

        scenario = scenario_from_text(text, source)
        self.cores = build_cores(scenario, self.kind, self.radar_timeout_s)
        self.g = scenario.parameters().environment.g
        self.period_ns = int(round(1e9 / scenario.pcc_rate_hz))
        self.radar_every = max(1, int(round(scenario.pcc_rate_hz / scenario.radar_rate_hz)))
        self.pubs = []
        for i, name in enumerate(self.cores):
            topic = "estimate" if i == 0 else f"estimate/{name}"
            pub = rc.publisher(self, "loco_msgs/msg/AdhesionEstimate", topic)
            self.pubs.append((name, pub, self.counter.wrap(pub, topic)))
        rc.wait_then(self, lambda: all(p.get_subscription_count() >= self.wait_for for _, p, _ in self.pubs),
                     self._subscribe, self.start_timeout, f"{self.wait_for} `estimate` subscribers")

    def _subscribe(self) -> None:
        rc.freeze_startup_heap()
        rc.stream_subscription(self, "geometry_msgs/msg/TwistWithCovarianceStamped", "radar/ground_speed", self._on_radar)
        rc.stream_subscription(self, "sensor_msgs/msg/Imu", "imu", self._on_imu)
        rc.stream_subscription(self, "sensor_msgs/msg/JointState", "motor_feedback", self._on_feedback)
        self.get_logger().info(f"running {', '.join(self.cores)} estimator(s), sync={self.sync}")

    # ------------------------------------------------------------ inputs
    def _on_radar(self, msg: Any) -> None:
        self.latest_radar = msg
        self.radar_stamps.append(m.stamp_of(msg))
        self.radar_history.append(msg)
        self._drain()

    def _on_imu(self, msg: Any) -> None:
        self.latest_imu = msg
        if self.sync == "stamp":
            self.imu_by_stamp[m.stamp_of(msg)] = msg
        self._drain()

    def _on_feedback(self, msg: Any) -> None:
        self.frames.append(msg)
        self._drain()

    def _radar_due(self, stamp_ns: int) -> bool:
        return (stamp_ns // self.period_ns) % self.radar_every == 0

    def _inputs_for(self, stamp_ns: int) -> tuple[Any, Any] | None:
        """(radar, imu) for frame `stamp_ns`, or None while it must wait (sync=stamp)."""
        if self.sync == "latest":
            return self.latest_radar, self.latest_imu
        imu = self.imu_by_stamp.get(stamp_ns)
        if imu is None:
            return None
        if self._radar_due(stamp_ns) and (not self.radar_stamps or self.radar_stamps[-1] < stamp_ns):
            return None
        radar = None
        for sample in reversed(self.radar_history):      # newest sample not after the frame
            if m.stamp_of(sample) <= stamp_ns:
                radar = sample
                break
        return radar, imu

    def _drain(self) -> None:
        while self.frames:
            frame = self.frames[0]
            stamp = m.stamp_of(frame)
            inputs = self._inputs_for(stamp)
            if inputs is None:
                return
            self.frames.popleft()
            radar, imu = inputs
            meas = m.measurements_from_msgs(frame, radar, imu, self.g)
            for name, _, publish in self.pubs:
                estimate = self.cores[name].step(meas)
                self.last_msgs[name] = m.estimate_msg(rc.wire_types, estimate, name, reuse=self.last_msgs.get(name))
                publish(rc.to_cdr(self.last_msgs[name]))
            self.processed += 1
            if self.sync == "stamp":
                for old in [s for s in self.imu_by_stamp if s <= stamp]:
                    del self.imu_by_stamp[old]

    def finish(self) -> None:
        rc.report_line({"node": NODE_NAME, "event": "stopped", "processed": self.processed,
                        "waiting_frames": len(self.frames), "published": dict(self.counter.counts)})


def main() -> int:
    return rc.main(NODE_NAME, EstimatorNode)


if __name__ == "__main__":
    sys.exit(main())
