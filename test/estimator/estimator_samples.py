"""A steady PCC sample for the estimator tests (5 m/s, constant torque, level IMU, fresh radar)."""

from __future__ import annotations

import numpy as np

from loco_core.signals import Measurements


def steady_sample(params, k, v=5.0, torque=2000.0, **overrides) -> Measurements:
    """Sample k (stamped k ms) of a train at v m/s with `torque` on every motor; fields overridden by name."""
    omega = v * params.traction.R / params.geometry.r
    stamp = k * 1_000_000
    m = Measurements(
        stamp_ns=stamp,
        motor_velocity=np.full(4, omega),
        motor_torque=np.full(4, torque),
        radar_speed=v,
        radar_stamp_ns=stamp,
        acceleration=0.0,
        pitch=0.0175,
        pitch_rate=0.0,
    )
    for key, value in overrides.items():
        setattr(m, key, value)
    return m
