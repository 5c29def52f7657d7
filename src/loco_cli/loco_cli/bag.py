"""An offline Recording (loco_cli.closed_loop) as a rosbag2, with the topics a graph run records."""

from __future__ import annotations

from pathlib import Path

from loco_core import messages as m
from loco_ros.bag import BagWriter


def write_recording(recording, path: Path | str, scenario_text: str) -> int:
    """Write an offline Recording as a bag; returns the message count."""
    scenario, g = recording.scenario, recording.params.environment.g
    noise = scenario.noise
    with BagWriter(path) as bag:
        t = bag.types
        first = recording.measurements[0].stamp_ns if recording.measurements else 0
        bag.write("scenario", first, t("std_msgs/msg/String")(data=scenario_text))
        for stamp, notch in recording.notches:
            bag.write("notch", stamp, m.notch_msg(t, stamp, notch))
        for k, meas in enumerate(recording.measurements):
            stamp = meas.stamp_ns
            bag.write("motor_feedback", stamp, m.motor_feedback_msg(t, meas))
            if meas.radar_stamp_ns == stamp:
                bag.write("radar/ground_speed", stamp, m.radar_msg(t, meas.radar_speed, stamp, noise.radar_speed_mps**2))
            bag.write("imu", stamp, m.imu_msg(t, meas, g, noise.pitch_rad**2, noise.pitch_rate_radps**2,
                                              noise.acceleration_mps2**2))
            for name, estimates in recording.estimates.items():
                topic = "estimate" if name == next(iter(recording.estimates)) else f"estimate/{name}"
                bag.write(topic, stamp, m.estimate_msg(t, estimates[k], name))
            bag.write("torque_command", stamp, m.torque_command_msg(t, recording.commands[k]))
            bag.write("sim/ground_truth", stamp, m.ground_truth_msg(t, recording.truths[k]))
        return bag.count
