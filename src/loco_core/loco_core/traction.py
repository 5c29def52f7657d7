"""Operator tractive effort command (2.1)-(2.3) and the per-motor torque setpoint (3.38).

The formulas are written once, as compiled scalar kernels (loco_core.jit); the public functions
take numpy arrays (or scalars) and run the same kernels, and the controller's compiled step
calls `setpoint_kernel` with `traction_constants(...)`.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loco_core.jit import kernel
from loco_core.params import Geometry, Traction
from loco_core.signals import NOTCH_MAX as NOTCH_MAX  # re-exported: callers import the notch range from here

# Layout of traction_constants(...), the array setpoint_kernel takes.
F_MAX, K_F, P_MAX, WHEEL_PER_MOTOR, TORQUE_PER_EFFORT = range(5)


def traction_constants(traction: Traction, geometry: Geometry) -> NDArray[np.float64]:
    """[F_max, k_f, P_max, r / R, r / (n_axles R)]: what setpoint_kernel reads."""
    return np.array(
        [
            traction.F_max,
            traction.k_f,
            traction.P_max,
            geometry.r / traction.R,
            geometry.r / (traction.n_axles * traction.R),
        ]
    )


@kernel
def _crossover(share: float, f_max: float, k_f: float, p_max: float) -> float:
    if share <= 0.0:
        return 0.0
    if k_f == 0.0:
        return share * p_max / f_max
    root = math.sqrt(f_max**2 - 4.0 * k_f * p_max)
    return share * (f_max - root) / (2.0 * k_f)


@kernel
def _effort(notch: float, wheel_velocity: float, f_max: float, k_f: float, p_max: float) -> float:
    """F_t of (2.1) at one wheel velocity; a NaN velocity gives NaN (unless the notch is 0)."""
    share = notch / NOTCH_MAX
    if share <= 0.0:
        return 0.0
    v = 0.0 if wheel_velocity < 0.0 else wheel_velocity
    if v < _crossover(share, f_max, k_f, p_max):
        effort = share * f_max - k_f * v  # current limited
    else:
        effort = share**2 * p_max / (1e-9 if v < 1e-9 else v)  # power limited
    cap = share * f_max
    return 0.0 if effort < 0.0 else (cap if effort > cap else effort)


@kernel
def _effort_array(
    wheel_velocity: NDArray[np.float64], out: NDArray[np.float64], notch: float, f_max: float, k_f: float, p_max: float
) -> None:
    for i in range(wheel_velocity.size):
        out[i] = _effort(notch, wheel_velocity[i], f_max, k_f, p_max)


@kernel
def setpoint_kernel(notch: float, motor_velocity: float, c: NDArray[np.float64]) -> float:
    """T* of (2.3), N m, for one motor at angular velocity motor_velocity (rad/s); c = traction_constants(...)."""
    wheel_velocity = c[WHEEL_PER_MOTOR] * motor_velocity
    torque: float = c[TORQUE_PER_EFFORT] * _effort(notch, wheel_velocity, c[F_MAX], c[K_F], c[P_MAX])
    return torque


@kernel
def _setpoint_array(
    motor_velocity: NDArray[np.float64], out: NDArray[np.float64], notch: float, c: NDArray[np.float64]
) -> None:
    for i in range(motor_velocity.size):
        out[i] = setpoint_kernel(notch, motor_velocity[i], c)


def crossover_velocity(notch: float, traction: Traction) -> float:
    """v_cross of (2.2), m/s: above it the effort is power limited."""
    return _crossover(notch / NOTCH_MAX, traction.F_max, traction.k_f, traction.P_max)


def _map(
    function: Callable[..., None], values: ArrayLike, *args: float | NDArray[np.float64]
) -> NDArray[np.float64] | np.float64:
    """function(values, out, *args) over the flattened values: an array of their shape (a 0-d input, a scalar)."""
    flat = np.asarray(values, dtype=float)
    out = np.empty(flat.shape)
    function(flat.reshape(-1), out.reshape(-1), *args)
    return out if out.ndim else out[()]


def tractive_effort(notch: float, wheel_velocity: ArrayLike, traction: Traction) -> NDArray[np.float64] | np.float64:
    """F_t of (2.1), N, for the whole locomotive at wheel surface velocity v_d (m/s).

    Traction only: the result lies in [0, (N/8) F_max] (a negative v_d, rolling
    back, gets the standstill effort).
    """
    return _map(_effort_array, wheel_velocity, float(notch), traction.F_max, traction.k_f, traction.P_max)


def torque_setpoint(
    notch: float, motor_velocity: ArrayLike, traction: Traction, geometry: Geometry
) -> NDArray[np.float64] | np.float64:
    """T* of (2.3), N m per motor, from each motor's own angular velocity (3.38)."""
    return _map(_setpoint_array, motor_velocity, float(notch), traction_constants(traction, geometry))


def max_motor_torque(traction: Traction, geometry: Geometry) -> float:
    """T_Mmax, N m: the standstill setpoint at notch 8, used for scaling (5.10b)."""
    return geometry.r / (traction.n_axles * traction.R) * traction.F_max
