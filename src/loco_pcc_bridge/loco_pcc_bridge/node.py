"""loco_pcc_bridge node: a PCC's TRDP-format telegrams as the sim node's topics, and back (a LifecycleNode).

    python -m loco_pcc_bridge.node --ros-args --params-file config/loco_pcc_bridge.yaml \\
        -p scenario_file:=config/scenarios/sec5_6.yaml -p autostart:=true

configure binds the UDP socket (loco_pcc_bridge.link.TrdpPort: every rule of the link); activate
publishes `scenario` (latched) and runs the exchange on the PCC's clock (loco_pcc.PccLoop): a fresh
sensor frame becomes the sim node's messages of a period (loco_pcc_bridge.messages), a `torque_command`
answering it a command telegram. deactivate, shutdown and error answer with zero torque and stop.
"""

from __future__ import annotations

import sys
from functools import partial
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from loco_core import messages as m
from loco_core.errors import LocoError
from loco_core.params import read_text_file
from loco_core.realtime import freeze_startup_heap
from loco_core.scenario import scenario_from_text
from loco_core.topics import BY_NAME
from loco_pcc.loop import PccLoop
from loco_pcc_bridge.link import LinkConfig, TrdpPort
from loco_pcc_bridge.messages import SampleMessages, diagnostics_cdr
from loco_pcc_bridge.node_parameters import BRIDGE_PARAMETERS
from loco_ros import intra, node_helpers as rc
from loco_ros.node_helpers import rclpy_types
from loco_ros.process import main as process_main

NODE_NAME = "loco_pcc_bridge"
SPIN_POLL_NS = 20_000  # spin: the socket is polled this often between the thread's other work
RECEIVE_WAIT_NS = 2_000_000  # thread: the longest blocking read (a stop waits no longer to answer)
OUTPUTS = ("scenario", "notch", "radar/ground_speed", "imu", "motor_feedback", "/diagnostics")
SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class BridgeNode(LifecycleNode):
    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        self.params = rc.declare_all(self, BRIDGE_PARAMETERS)
        if self.get_parameter("use_sim_time").value:
            raise rc.NodeError(
                "parameter use_sim_time: must be false on loco_pcc_bridge (no /clock: stamps are "
                "the PCC's sample times)"
            )
        self.port: TrdpPort | None = None  # configured: the link, and the loop on its clock
        self.loop: PccLoop | None = None
        self.transition_error: str | None = None
        self.counter = rc.Counter()
        self._diagnostics_timer: Any = None

    def start(self) -> None:
        for step, trigger in (("configure", self.trigger_configure), ("activate", self.trigger_activate)):
            if self.params["autostart"] and trigger() != SUCCESS:
                raise rc.NodeError(self.transition_error or f"{step} failed")

    def on_configure(self, state) -> TransitionCallbackReturn:
        p = self.params
        if p["receive_mode"] == "spin" and not rc.has_bus(self):
            return self._refuse(
                "parameter receive_mode: spin needs the loop of loco_ros.process (its bus: "
                "loco_ros.intra); with another executor use thread"
            )
        try:
            path = rc.existing_file(p["scenario_file"], "scenario_file")
            self.scenario_text = read_text_file(path)
            scenario = scenario_from_text(self.scenario_text, str(path))
            self.port = TrdpPort(LinkConfig.from_parameters(p, scenario.pcc_rate_hz))
            self.port.open()
        except LocoError as error:
            return self._refuse(str(error))
        self.loop = PccLoop(self.port, self._publish_sample)  # on the PCC's clock
        self.builder = SampleMessages(scenario)
        self.builder.warm_up()
        self.raw_pub = {topic: rc.publisher(self, BY_NAME[topic].type, topic, lifecycle=True) for topic in OUTPUTS}
        self.pub = {topic: self.counter.wrap(pub, topic) for topic, pub in self.raw_pub.items()}
        self.command_sub = rc.stream_subscription(
            self, "loco_msgs/msg/TorqueCommand", "torque_command", self._on_command
        )
        self.get_logger().info(
            f"configured: sensor frames on udp://{self.port.bound} from {p['pcc_address']}:"
            f"{p['pcc_source_port'] or '*'}, commands to {self.port.config.pcc.url}"
        )
        return SUCCESS

    def _refuse(self, message: str) -> TransitionCallbackReturn:
        self.transition_error = message
        if not self.params["autostart"]:  # with autostart, main() prints it as the one error line
            self.get_logger().error(message)
        self._close()
        self.port = None
        return FAILURE

    def on_activate(self, state) -> TransitionCallbackReturn:
        super().on_activate(state)
        self.pub["scenario"](rclpy_types("std_msgs/msg/String")(data=self.scenario_text))
        self.port.restart_exchange()
        self.loop.start()
        if self.params["receive_mode"] == "spin":  # the process's loop reads the socket between its work
            self.loop.tick_with(partial(rc.call_at, self), SPIN_POLL_NS)
        else:
            self.loop.run_thread(RECEIVE_WAIT_NS, self._read_failed)
        self._diagnostics_timer = self.create_timer(
            self.params["diagnostics_period_s"], self._diagnostics_due, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        wait_for = self.params["wait_for_subscribers"]
        rc.wait_then(
            self,
            lambda: (
                self.raw_pub["motor_feedback"].get_subscription_count() >= wait_for
                and self.command_sub.get_publisher_count() >= (1 if wait_for else 0)
            ),
            self._connected,
            self.params["start_timeout_s"],
            f"{wait_for} motor_feedback subscribers and a torque_command publisher",
        )
        return SUCCESS

    def _connected(self) -> None:
        freeze_startup_heap()
        self.get_logger().info("graph connected; exchanging telegrams")
        rc.report_line({"node": NODE_NAME, "event": "connected", "bridge": f"udp://{self.port.bound}"})

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._stop_exchange()
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._close()
        for pub in self.raw_pub.values():
            self.destroy_lifecycle_publisher(intra.release(pub))
        intra.destroy_subscription(self, self.command_sub)
        self.port = self.loop = None
        return SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._stop_exchange()
        self._close()
        return SUCCESS

    on_error = on_shutdown

    def _stop_exchange(self) -> None:
        """Stop taking frames, answer the newest with zero torque (TrdpPort.stop), publish the final /diagnostics."""
        if self.loop is None or not self.loop.running:
            return
        self.loop.stop()
        self._diagnostics_timer.cancel()
        self.port.stop(self._publish_sample)
        self._publish_diagnostics()

    def _close(self) -> None:
        if self.port is not None:
            self.port.close()

    def _read_failed(self, error: Exception) -> None:
        if self.context.ok():  # not while the process is shutting down
            rc.fail(self, f"receive thread: {error}")

    def _publish_sample(self, sample, timed: bool = True) -> None:
        for topic, data in self.builder.build(sample):
            self.pub[topic](data)

    def _on_command(self, msg: Any) -> None:
        sent = self.loop.command(m.stamp_of(msg), msg.torque_setpoint, msg.mode, msg.fault_flags)
        if sent and self.port.status_waiting:
            self._publish_diagnostics()

    def _diagnostics_due(self) -> None:
        if self.port.status_due():  # else right after the next command (TrdpPort.status_due)
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        self.pub["/diagnostics"](diagnostics_cdr(self.port.status(), self.port.config.pcc.url))

    def finish(self) -> None:
        """Process shutdown (SIGINT/SIGTERM): zero torque and stop, then the summary line."""
        self.on_shutdown(None)
        summary = self.port.summary() if self.port is not None else {}
        rc.report_line(
            {"node": NODE_NAME, "event": "stopped", "published_by_topic": dict(self.counter.counts), **summary}
        )

    def destroy_node(self) -> None:
        """And the lifecycle state machine: rclpy leaves it holding the node and its DDS participant."""
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()


def main() -> int:
    return process_main(NODE_NAME, BridgeNode)


if __name__ == "__main__":
    sys.exit(main())
