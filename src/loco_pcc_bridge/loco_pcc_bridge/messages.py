"""A received sample as the messages the sim node publishes for a period, and the link's diagnostics: CDR, no rclpy.

Same builders (loco_core.messages), same types and serialisation (loco_bag.cdr.wire_types,
to_cdr), same order as loco_sim's SimSource: `notch` when it changed, `radar/ground_speed`
when the frame carries a new radar sample (stamped with its radar time), `imu`,
`motor_feedback` last (the PCC tick the estimator and controller fire on). The sensor noise
variances in the covariances and g (to restore the IMU's specific force from the frame's
gravity-free acceleration) come from the run's scenario file, as in the sim.
"""

from __future__ import annotations

from typing import Any

from loco_core import messages as m
from loco_core.scenario import Scenario
from loco_core.signals import Measurements, TorqueCommand
from loco_pcc_bridge.link import LinkStatus, Sample
from loco_bag.cdr import from_cdr, to_cdr, wire_types


class SampleMessages:
    """Builds one sample's messages, reusing the previous ones (as the sim node does)."""

    def __init__(self, scenario: Scenario):
        self.noise = scenario.noise
        self.g = scenario.parameters().environment.g
        self._last: dict[str, Any] = {}

    def warm_up(self) -> None:
        """Build every message once, decode a torque command once, and forget them: rosbags generates a
        type's (de)serialiser on its first use (some 100 ms for these), which must not fall on the first
        sample of a real-time run."""
        self.build(
            Sample(
                measurements=Measurements(stamp_ns=0),
                sample_index=0,
                notch=0,
                notch_changed=True,
                radar_new=True,
                pcc_flags=0,
                received_ns=0,
            )
        )
        self._last.clear()
        from_cdr(to_cdr(m.torque_command_msg(wire_types, TorqueCommand(stamp_ns=0))), "loco_msgs/msg/TorqueCommand")

    def build(self, sample: Sample) -> list[tuple[str, bytes]]:
        """(topic, CDR bytes) in publish order."""
        meas = sample.measurements
        out: list[tuple[str, Any]] = []
        if sample.notch_changed and sample.notch is not None:  # changed: a valid notch
            out.append(("notch", m.notch_msg(wire_types, meas.stamp_ns, sample.notch)))
        out += m.sensor_msgs(wire_types, meas, self.g, self.noise, sample.radar_new, self._last)
        return [(topic, to_cdr(msg)) for topic, msg in out]


DIAGNOSTIC_NAME = "loco_pcc_bridge: PCC link"


def diagnostics_cdr(status: LinkStatus, hardware_id: str) -> bytes:
    """/diagnostics: one DiagnosticStatus whose level is the link state (diagnostic_msgs' level of that name),
    stamped with the PCC's clock as estimated from the newest sample."""
    t = wire_types
    level = getattr(t("diagnostic_msgs/msg/DiagnosticStatus"), status.state)
    entry = t("diagnostic_msgs/msg/DiagnosticStatus")(
        level=level,
        name=DIAGNOSTIC_NAME,
        message=status.message,
        hardware_id=hardware_id,
        values=[t("diagnostic_msgs/msg/KeyValue")(key=key, value=value) for key, value in status.values.items()],
    )
    return to_cdr(t("diagnostic_msgs/msg/DiagnosticArray")(header=m.header(t, status.pcc_time_ns, ""), status=[entry]))
