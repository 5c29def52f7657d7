"""Sensor fault switches (mock hardware, for tests): the same fault offline and in the graph.

A fault acts on the PCC sample inside its window [start_s, end_s) of simulation time:
- `motor_nan`: motor 12's velocity and motor 21's torque read NaN;
- `imu_nan`: acceleration, pitch and pitch rate read NaN;
- `radar_out_of_range`: the radar reads OUT_OF_RANGE_SPEED_MPS;
- `radar_silent`: the radar reports nothing new (the sample keeps its last reading and stamp).
  In lock-step the estimator waits for each due radar sample, so this one is a real-time fault.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

from loco_core.signals import Measurements

FaultKind = Literal["none", "motor_nan", "imu_nan", "radar_out_of_range", "radar_silent"]
FAULT_KINDS: tuple[str, ...] = ("none", "motor_nan", "imu_nan", "radar_out_of_range", "radar_silent")
OUT_OF_RANGE_SPEED_MPS = 1.0e6


@dataclass(frozen=True)
class SensorFault:
    kind: FaultKind = "none"
    start_s: float = 0.0
    end_s: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"fault must be one of {', '.join(FAULT_KINDS)}, got {self.kind!r}")

    def active(self, time_s: float) -> bool:
        return self.kind != "none" and self.start_s <= time_s < self.end_s


class FaultInjector:
    """Applies a SensorFault to each sample in turn (it remembers the radar reading for `radar_silent`)."""

    def __init__(self, fault: SensorFault):
        self.fault = fault
        self._radar = (math.nan, 0)

    def apply(self, meas: Measurements, time_s: float) -> Measurements:
        kind = self.fault.kind if self.fault.active(time_s) else "none"
        if kind == "motor_nan":
            velocity, torque = meas.motor_velocity.copy(), meas.motor_torque.copy()
            velocity[1], torque[2] = math.nan, math.nan
            meas = dataclasses.replace(meas, motor_velocity=velocity, motor_torque=torque)
        elif kind == "imu_nan":
            meas = dataclasses.replace(meas, acceleration=math.nan, pitch=math.nan, pitch_rate=math.nan)
        if meas.radar_stamp_ns == meas.stamp_ns and kind != "radar_silent":  # a new radar reading
            speed = OUT_OF_RANGE_SPEED_MPS if kind == "radar_out_of_range" else meas.radar_speed
            self._radar = (speed, meas.radar_stamp_ns)
        if (meas.radar_speed, meas.radar_stamp_ns) != self._radar:  # the last reading as the radar reported it
            meas = dataclasses.replace(meas, radar_speed=self._radar[0], radar_stamp_ns=self._radar[1])
        return meas
