"""loco_sim node: the simulator (or a recorded bag) standing in for the PCC.

    python -m loco_sim.node --ros-args --params-file config/loco_sim.yaml -p scenario:=config/scenarios/sec5_6.yaml

Publishes per period, in this order: `notch` (latched) when it changes, radar/ground_speed
(when the radar sampled), imu, motor_feedback (the PCC tick), sim/ground_truth, /clock at
`clock_rate_hz` and sim/status every `status_every` periods; `scenario` (latched, the
scenario file's text) once. Subscribes torque_command. The timing modes and the fallback
torque are specified in docs/interfaces.md ("Timing modes"); this module only maps them onto
Simulator.measure/truth/step and rclpy timers and callbacks.

Sources: `replay_bag` empty -> the Simulator; set -> the sensor topics, ground truth, notch
and scenario of that bag, republished period by period (the commands do not act on it).
"""

from __future__ import annotations

import math
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from loco_cli import ros_common as rc
from loco_core import messages as m

NODE_NAME = "loco_sim"
TIMING_MODES = ("lockstep", "realtime")
FAULTS = ("none", "motor_nan", "imu_nan", "radar_out_of_range", "radar_silent")
OUT_OF_RANGE_SPEED_MPS = 1.0e6
TIMER_EARLY_S = 20e-6
"""A backstop timer event this close before the deadline is taken as the deadline's (timer granularity)."""
LATENCY_KEEP = 2000
"""Publish times of this many recent periods are kept to match late commands for the latency."""

# SimStatus.timing_mode
LOCKSTEP, REALTIME, REPLAY = 0, 1, 2
SIM_FALLBACK_TORQUE = 1


@dataclass
class Frame:
    """One period's outgoing messages as CDR bytes, in publish order (the notch as an rclpy message or bytes)."""

    stamp_ns: int
    messages: list[tuple[str, Any]]
    notch: tuple[int, Any] | None = None     # (value, message) when the notch changes at this period


class SimSource:
    """Frames from the Simulator; `advance(torque, fallback)` holds the torque over the period."""

    def __init__(self, scenario, text: str, fault: str, fault_window: tuple[float, float]):
        from loco_sim.simulator import Simulator

        self.scenario, self.text = scenario, text
        self.sim = Simulator(scenario)
        self.g = self.sim.params.environment.g
        self.fault, self.fault_window = fault, fault_window
        self._last_notch: int | None = None
        self._last_msgs: dict[str, Any] = {}
        self._fallback = False
        noise = scenario.noise
        self._variances = (noise.radar_speed_mps ** 2, noise.pitch_rad ** 2, noise.pitch_rate_radps ** 2,
                           noise.acceleration_mps2 ** 2)

    @property
    def periods(self) -> int:
        return self.scenario.periods

    @property
    def finished(self) -> bool:
        return self.sim.finished

    def frame(self) -> Frame:
        sim, t = self.sim, rc.wire_types
        meas, truth = sim.measure(), sim.truth()
        if self._fallback:
            truth.sim_flags |= SIM_FALLBACK_TORQUE
        stamp = meas.stamp_ns
        radar_variance, pitch_var, rate_var, accel_var = self._variances
        faulty = self.fault != "none" and self.fault_window[0] <= sim.time_s < self.fault_window[1]
        if faulty:                          # mock-hardware fault switch (tests), never used by default
            if self.fault == "motor_nan":
                meas.motor_velocity = meas.motor_velocity.copy()
                meas.motor_velocity[1] = math.nan
                meas.motor_torque = meas.motor_torque.copy()
                meas.motor_torque[2] = math.nan
            elif self.fault == "imu_nan":
                meas.acceleration = meas.pitch = meas.pitch_rate = math.nan
            elif self.fault == "radar_out_of_range":
                meas.radar_speed = OUT_OF_RANGE_SPEED_MPS
        out: list[tuple[str, Any]] = []
        last = self._last_msgs
        if meas.radar_stamp_ns == stamp and not (faulty and self.fault == "radar_silent"):
            out.append(("radar/ground_speed", m.radar_msg(t, meas.radar_speed, stamp, radar_variance,
                                                          reuse=last.get("radar/ground_speed"))))
        out.append(("imu", m.imu_msg(t, meas, self.g, pitch_var, rate_var, accel_var, reuse=last.get("imu"))))
        out.append(("sim/ground_truth", m.ground_truth_msg(t, truth, reuse=last.get("sim/ground_truth"))))
        out.append(("motor_feedback", m.motor_feedback_msg(t, meas, reuse=last.get("motor_feedback"))))
        last.update(out)
        notch = sim.notch()
        change = None
        if notch != self._last_notch:
            self._last_notch = notch
            change = (notch, m.notch_msg(rc.rclpy_types, stamp, notch))
        return Frame(stamp, [(topic, rc.to_cdr(msg)) for topic, msg in out], change)

    def advance(self, torque: np.ndarray, fallback: bool) -> None:
        self._fallback = fallback
        self.sim.step(torque)


class ReplaySource:
    """Frames from a recorded bag (raw CDR), grouped by header stamp = log time (loco_cli.bag)."""

    TOPICS = ("radar/ground_speed", "imu", "sim/ground_truth", "motor_feedback")

    def __init__(self, bag_path: str):
        from rosbags.rosbag2 import Reader
        from rosbags.rosbag2.errors import ReaderError

        from loco_core.scenario import scenario_from_text

        by_stamp: dict[int, dict[str, bytes]] = {}
        notches: dict[int, bytes] = {}
        self.text = ""
        try:
            with Reader(bag_path) as reader:
                wanted = [c for c in reader.connections if c.topic in self.TOPICS + ("notch", "scenario")]
                for connection, log_ns, raw in reader.messages(connections=wanted):
                    if connection.topic == "scenario":
                        self.text = self.text or rc.from_cdr(bytes(raw), "std_msgs/msg/String").data
                    elif connection.topic == "notch":
                        notches[int(log_ns)] = bytes(raw)
                    else:
                        by_stamp.setdefault(int(log_ns), {})[connection.topic] = bytes(raw)
        except (ReaderError, FileNotFoundError, OSError) as error:
            raise rc.NodeError(f"parameter replay_bag: {bag_path}: not a readable rosbag2: {error}") from None
        if not self.text:
            raise rc.NodeError(f"parameter replay_bag: {bag_path}: no 'scenario' message")
        self.scenario = scenario_from_text(self.text, f"{bag_path} (scenario)")
        self._stamps = sorted(s for s, topics in by_stamp.items() if "motor_feedback" in topics)
        if not self._stamps:
            raise rc.NodeError(f"parameter replay_bag: {bag_path}: no motor_feedback messages")
        self._by_stamp, self._notches = by_stamp, sorted(notches.items())
        self.k = 0

    @property
    def periods(self) -> int:
        return len(self._stamps)

    @property
    def finished(self) -> bool:
        return self.k >= len(self._stamps)

    def frame(self) -> Frame:
        stamp = self._stamps[self.k]
        topics = self._by_stamp[stamp]
        out = [(topic, topics[topic]) for topic in self.TOPICS if topic in topics]
        change = None
        while self._notches and self._notches[0][0] <= stamp:
            change = (None, self._notches.pop(0)[1])
        return Frame(stamp, out, change)

    def advance(self, torque: np.ndarray, fallback: bool) -> None:
        self.k += 1                          # open loop: the recorded plant does not see the commands


class SimNode(rc.Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        d = rc.declare
        scenario_path = d(self, "scenario", "", "scenario file (YAML, config/scenarios/); the single source of "
                          "scenario facts: rates, duration, seed, noise, notch and adhesion schedules")
        self.mode = d(self, "timing_mode", "lockstep", "lockstep: advance when the command stamped k arrived; "
                      "realtime: advance on a wall-clock PCC timer with the latest command", choices=TIMING_MODES)
        replay = d(self, "replay_bag", "", "rosbag2 directory to republish instead of simulating (empty: simulate)")
        self.wait_for = d(self, "wait_for_subscribers", 2, "matched motor_feedback subscribers (and >= 1 "
                          "torque_command publisher) required before period 0 is published, count",
                          minimum=0, maximum=100)
        self.start_timeout = d(self, "start_timeout_s", 60.0, "give up when the graph is not connected "
                               "after this long, s", minimum=0.1, maximum=3600.0)
        self.fallback_periods = d(self, "fallback_periods", 10, "realtime: consecutive periods without their "
                                  "command before the fallback torque applies, periods", minimum=1, maximum=100000)
        self.fallback_ramp_s = d(self, "fallback_ramp_s", 0.5, "fallback: time to ramp the torque from the last "
                                 "applied value to zero, s", minimum=0.0, maximum=60.0)
        self.clock_rate_hz = d(self, "clock_rate_hz", 100.0, "/clock publish rate, Hz (at most the PCC rate; "
                               "every node stamps from its inputs, so /clock only drives node time)",
                               minimum=0.1, maximum=1.0e6)
        self.spin_wait = d(self, "spin_wait", True, "realtime: once a period's command is in, spin-wait for "
                           "the next tick instead of sleeping until the timer (a wake-up costs ~0.1-1 ms on "
                           "small VMs; costs a core while waiting)")
        self.status_every = d(self, "status_every", 10, "publish sim/status every this many periods, periods",
                              minimum=1, maximum=1000000)
        fault = d(self, "fault", "none", "sensor fault switch for tests (mock hardware)", choices=FAULTS)
        fault_start = d(self, "fault_start_s", 0.0, "fault window start, s (simulation time)", minimum=0.0)
        fault_end = d(self, "fault_end_s", 0.0, "fault window end, s (simulation time)", minimum=0.0)
        d(self, "executor", rc.DEFAULT_EXECUTOR, "rclpy executor of this process", choices=rc.EXECUTORS)
        if self.get_parameter("use_sim_time").value:
            raise rc.NodeError("parameter use_sim_time: must be false on loco_sim (it is the /clock source)")

        if replay:
            self.source: Any = ReplaySource(replay)
            self.timing_code = REPLAY
        else:
            from loco_core.scenario import load_scenario

            path = rc.existing_file(scenario_path, "scenario")
            self.source = SimSource(load_scenario(path), path.read_text(), fault, (fault_start, fault_end))
            self.timing_code = LOCKSTEP if self.mode == "lockstep" else REALTIME
        self.scenario = self.source.scenario
        self.dt = self.scenario.dt
        self.period_ns = int(round(1e9 / self.scenario.pcc_rate_hz))
        self.clock_every = max(1, int(round(self.scenario.pcc_rate_hz / self.clock_rate_hz)))

        from loco_cli.bag import TOPIC_TYPES

        self.counter = rc.Counter()
        self.raw_pub: dict[str, Any] = {}
        self.pub: dict[str, Any] = {}
        types = dict(TOPIC_TYPES, **{"/clock": "rosgraph_msgs/msg/Clock"})
        for topic in ("scenario", "notch", "/clock", "radar/ground_speed", "imu", "sim/ground_truth",
                      "motor_feedback", "sim/status"):
            self.raw_pub[topic] = rc.publisher(self, types[topic], topic)
            self.pub[topic] = self.counter.wrap(self.raw_pub[topic], topic)
        self.command_sub = rc.stream_subscription(self, "loco_msgs/msg/TorqueCommand", "torque_command", self._on_command)

        # loop state
        self.k = 0                        # period whose samples are out (or about to be)
        self.started = False
        self.done = False
        self.latest: Any = None           # latest TorqueCommand message received
        self._latest_arrival = 0.0        # perf_counter time it arrived
        self._deadline = 0.0              # realtime: when the next tick is due (perf_counter)
        self.last_applied = np.zeros(4)
        self.fallback = False
        self.fallback_from = np.zeros(4)
        self.fallback_started_k = 0
        self.fallback_count = 0           # periods with fallback torque
        self.fallback_entries = 0
        self.first_fallback_after = None  # periods after the last on-time command
        self.misses = 0
        self.misses_in_row = 0
        self.stale_commands = 0
        self.published_at: OrderedDict[int, int] = OrderedDict()
        self.latencies_ns: list[int] = []
        self.last_latency_s = 0.0
        self.tick_overruns = 0
        self.wall_started = 0.0
        self.wall_finished = 0.0

    # ------------------------------------------------------------ start-up
    def start(self) -> None:
        # The scenario goes out first (latched): the estimator and controller build their cores
        # from it, and only then subscribe to the sensors the sim waits for.
        self.pub["scenario"](rc.rclpy_types("std_msgs/msg/String")(data=self.source.text))

        def connected() -> bool:
            return (self.command_sub.get_publisher_count() >= (1 if self.wait_for else 0)
                    and self._matched("motor_feedback") >= self.wait_for)

        rc.wait_then(self, connected, self._begin, self.start_timeout,
                     f"{self.wait_for} motor_feedback subscribers and a torque_command publisher")

    def _matched(self, topic: str) -> int:
        return self.raw_pub[topic].get_subscription_count()

    def _begin(self) -> None:
        rc.freeze_startup_heap()
        self.started = True
        self.wall_started = time.perf_counter()
        self.get_logger().info(f"graph connected; {self.mode} run of {self.scenario.name}, "
                               f"{self.source.periods} periods")
        if self.mode == "lockstep":
            self._publish_period()
        else:
            from rclpy.clock import Clock, ClockType

            self.timer = self.create_timer(self.dt, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._deadline = time.perf_counter()
            self._tick()

    # ------------------------------------------------------------ publishing
    def _publish_period(self) -> None:
        if self.source.finished:
            self._finish_run()
            return
        frame = self.source.frame()
        if frame.notch is not None:
            self.pub["notch"](frame.notch[1])
        # The estimator's inputs first (the loop's critical path); truth and /clock after
        deferred = []
        for topic, msg in frame.messages:
            if topic == "sim/ground_truth":
                deferred.append((topic, msg))
                continue
            if topic == "motor_feedback":
                self._remember_publish(frame.stamp_ns)
            self.pub[topic](msg)
        for topic, msg in deferred:
            self.pub[topic](msg)
        if self.k % self.clock_every == 0:
            t = rc.rclpy_types
            sec, nanosec = m.split_stamp(frame.stamp_ns)
            self.pub["/clock"](t("rosgraph_msgs/msg/Clock")(clock=t("builtin_interfaces/msg/Time")(
                sec=sec, nanosec=nanosec)))
        self.current_stamp = frame.stamp_ns
        if self.k % self.status_every == 0:
            self._publish_status(frame.stamp_ns)

    def _publish_status(self, stamp_ns: int) -> None:
        t = rc.rclpy_types
        self.pub["sim/status"](t("loco_msgs/msg/SimStatus")(
            header=m.header(t, stamp_ns), period=self.k, deadline_misses=self.misses,
            last_latency_s=self.last_latency_s, timing_mode=self.timing_code, fallback_active=self.fallback))

    def _remember_publish(self, stamp_ns: int) -> None:
        self.published_at[stamp_ns] = time.perf_counter_ns()
        while len(self.published_at) > LATENCY_KEEP:
            self.published_at.popitem(last=False)

    # ------------------------------------------------------------ commands
    def _on_command(self, msg: Any) -> None:
        stamp = m.stamp_of(msg)
        sent = self.published_at.pop(stamp, None)
        if sent is not None:
            latency = time.perf_counter_ns() - sent
            self.latencies_ns.append(latency)
            self.last_latency_s = latency * 1e-9
        if not self.started or self.done:
            return
        if self.mode == "lockstep":
            if stamp != self.current_stamp:
                self.stale_commands += 1
                return
            torque = np.asarray(msg.torque_setpoint, dtype=float)
            fallback = torque.shape != (4,) or not np.all(np.isfinite(torque))
            self._advance(self._fallback_torque() if fallback else torque, fallback)
            self._publish_period()
        else:
            if self.latest is None or stamp >= m.stamp_of(self.latest):
                self.latest = msg
                self._latest_arrival = time.perf_counter()
            else:
                self.stale_commands += 1
            if self.spin_wait and stamp == self.current_stamp and self._latest_arrival <= self._deadline:
                while time.perf_counter() < self._deadline:     # spin to the tick: no wake-up to wait for
                    pass
                self._tick()

    def _fallback_torque(self) -> np.ndarray:
        """Linear ramp from the torque applied when the fallback began to zero over fallback_ramp_s."""
        if not self.fallback:
            self.fallback_from = self.last_applied.copy()
            self.fallback_started_k = self.k
        elapsed = (self.k - self.fallback_started_k + 1) * self.dt
        scale = 0.0 if self.fallback_ramp_s <= 0.0 else max(0.0, 1.0 - elapsed / self.fallback_ramp_s)
        return self.fallback_from * scale

    def _advance(self, torque: np.ndarray, fallback: bool) -> None:
        if fallback:
            torque = self._fallback_torque()
            if not self.fallback:
                self.fallback_entries += 1
                self.get_logger().warn(f"period {self.k}: no valid torque command for {self.misses_in_row} "
                                       "periods: fallback torque (ramp to zero)")
            self.fallback_count += 1
        elif self.fallback:
            self.get_logger().info(f"period {self.k}: commands resumed: fallback ends")
        self.fallback = fallback
        self.source.advance(torque, fallback)
        self.last_applied = np.asarray(torque, dtype=float).copy()
        self.k += 1

    def _on_timer(self) -> None:
        """Realtime backstop: the tick when the period's command has not come by its deadline.

        The timer restarts at every tick, so it fires one period after the last one; an event
        that was queued behind a tick already made from the command callback is ignored.
        """
        if time.perf_counter() >= self._deadline - TIMER_EARLY_S:
            self._tick()

    def _tick(self) -> None:
        """Realtime: finish period k-1 with the latest command, then publish period k.

        Due at `_deadline` (a fixed schedule; after a stall the lost ticks are skipped). A
        command counts for period k-1 only if it arrived by then. With spin_wait the tick runs
        from the command callback at the deadline; the timer ticks only when a command is missing.
        """
        now = time.perf_counter()
        behind = int((now - self._deadline) // self.dt)
        if behind >= 1:                          # a stall: skip the lost ticks, keep the timer's phase
            self.tick_overruns += 1
            self._deadline += behind * self.dt
        deadline = self._deadline
        self._deadline += self.dt
        self.timer.reset()
        if self.done:
            return
        if hasattr(self, "current_stamp"):
            on_time = (self.latest is not None and m.stamp_of(self.latest) == self.current_stamp
                       and self._latest_arrival <= deadline)
            if on_time:
                self.misses_in_row = 0
                torque = np.asarray(self.latest.torque_setpoint, dtype=float)
                fallback = torque.shape != (4,) or not np.all(np.isfinite(torque))
            else:
                self.misses += 1
                self.misses_in_row += 1
                fallback = self.misses_in_row >= self.fallback_periods
                torque = (np.asarray(self.latest.torque_setpoint, dtype=float) if self.latest is not None
                          else np.zeros(4))
                if not np.all(np.isfinite(torque)):
                    fallback = True
            self._advance(torque, fallback)
        self._publish_period()

    # ------------------------------------------------------------ the end
    def _finish_run(self) -> None:
        self.done = True
        self.wall_finished = time.perf_counter()
        self._publish_status(getattr(self, "current_stamp", 0))
        if hasattr(self, "timer"):
            self.timer.cancel()
        self.get_logger().info(f"finished {self.k} periods in {self.wall_finished - self.wall_started:.2f} s")
        rc.report_line({"node": NODE_NAME, "event": "finished", **self.summary()})

    def summary(self) -> dict[str, Any]:
        lat = np.array(self.latencies_ns, dtype=float) * 1e-9
        wall = (self.wall_finished or time.perf_counter()) - self.wall_started if self.started else 0.0

        def pct(q: float):
            return float(np.percentile(lat, q)) if lat.size else None

        return {"periods": self.k, "mode": self.mode, "replay": self.timing_code == REPLAY,
                "wall_s": wall, "periods_per_s": self.k / wall if wall > 0 else None,
                "deadline_misses": self.misses, "fallback_periods": self.fallback_count,
                "fallback_entries": self.fallback_entries, "stale_commands": self.stale_commands,
                "tick_overruns": self.tick_overruns,
                "latency_s": {"p50": pct(50), "p99": pct(99), "max": float(lat.max()) if lat.size else None,
                              "count": int(lat.size)},
                "published": dict(self.counter.counts)}

    def finish(self) -> None:
        if not self.done:
            rc.report_line({"node": NODE_NAME, "event": "stopped", **self.summary()})
        else:
            rc.report_line({"node": NODE_NAME, "event": "stopped", "published": dict(self.counter.counts)})


def main() -> int:
    return rc.main(NODE_NAME, SimNode)


if __name__ == "__main__":
    sys.exit(main())
