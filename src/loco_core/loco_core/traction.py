"""Operator tractive effort command (2.1)-(2.3) and the per-motor torque setpoint (3.38)."""

from __future__ import annotations

import math

import numpy as np

from loco_core.params import Geometry, Traction
from loco_core.signals import NOTCH_MAX


def crossover_velocity(notch: float, traction: Traction) -> float:
    """v_cross of (2.2), m/s: above it the effort is power limited."""
    share = notch / NOTCH_MAX
    if share <= 0.0:
        return 0.0
    if traction.k_f == 0.0:
        return share * traction.P_max / traction.F_max
    root = math.sqrt(traction.F_max**2 - 4.0 * traction.k_f * traction.P_max)
    return share * (traction.F_max - root) / (2.0 * traction.k_f)


def tractive_effort(notch: float, wheel_velocity, traction: Traction):
    """F_t of (2.1), N, for the whole locomotive at wheel surface velocity v_d (m/s).

    Traction only: the result lies in [0, (N/8) F_max] (a negative v_d, rolling
    back, gets the standstill effort).
    """
    share = notch / NOTCH_MAX
    v = np.maximum(np.asarray(wheel_velocity, dtype=float), 0.0)
    if share <= 0.0:
        return np.zeros_like(v)
    v_cross = crossover_velocity(notch, traction)
    current_limited = share * traction.F_max - traction.k_f * v
    power_limited = share**2 * traction.P_max / np.maximum(v, 1e-9)
    return np.clip(np.where(v < v_cross, current_limited, power_limited), 0.0, share * traction.F_max)


def torque_setpoint(notch: float, motor_velocity, traction: Traction, geometry: Geometry):
    """T* of (2.3), N m per motor, from each motor's own angular velocity (3.38)."""
    wheel_velocity = geometry.r / traction.R * np.asarray(motor_velocity, dtype=float)
    return geometry.r / (traction.n_axles * traction.R) * tractive_effort(notch, wheel_velocity, traction)


def max_motor_torque(traction: Traction, geometry: Geometry) -> float:
    """T_Mmax, N m: the standstill setpoint at notch 8, used for scaling (5.10b)."""
    return geometry.r / (traction.n_axles * traction.R) * traction.F_max
