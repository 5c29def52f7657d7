"""Sliding-mode slip controller (seed Section 2.5.6, (2.16)-(2.17)): kind 'smc', and its integral variant.

Same inputs and outputs as the PI of Fig 2.6 / Fig 5.3 (the slip ratio and its reference in, the
reaction torque T_react in [0, T_c] out, T = T_c - T_react), per axle, plus the estimator's adhesion
force and acceleration for the equivalent control (below). Kind 'smc' runs it on the reference
adaptation, ceiling and axle guard of kind 'robust' (controller.py); this module is the law alone.

Plant (the rigid wheelset, every torsional spring rigid; G_new (5.19) at low frequency, plant.py's
rigid_body_gain k = r R / J):

    d v_s / dt = k (T_M - T_L),   T_L = (r / R) F_a + a / k                       load torque, N m
    tau_M dT_M / dt = T - T_M                                                     motor lag (Table B.8)

Sliding variable: s = lambda - lambda_R (2.16), multiplied by v_hat as the PI's error is (5.15), so
that the design does not depend on the speed: sigma = v_hat s = v_s - v_hat lambda_R (m/s).
Smoothed switching (2.17): f(sigma) = sigma / (|sigma| + delta); with delta in slip velocity this is
(2.17) on s with the boundary layer delta / v_hat in slip ratio.

Law (first-order sliding mode with equivalent control):

    T      = T_L_hat - K f(sigma) [- I]                 (the axle's torque)
    T_react = clip(T_c - T, 0, T_c)                     (reaction increased if s > 0, decreased if s < 0)
    T_L_hat = (r / R) F_a_hat + a_hat / k              (equivalent control: the torque that holds sigma)
    integral variant: dI/dt = (K / tau_I) f(sigma),   |I| <= K   (estimates the residual perturbation)

The derivation of K, delta and tau_I from the plant is in `smc_design` (and docs/controller.md,
"Sliding-mode and model-predictive slip control"). In short: K from the bound on the adhesion
torque the equivalent control leaves (the estimator's adhesion force error) plus a reaching rate
that takes sigma from v_smax (5.10a) to the layer within reaching_time_s; delta from the motor lag:
inside the layer the law is linear, tau_M sigma'' + sigma' + k (K / delta) sigma = 0, and
delta = K / K_b with K_b = 1 / (4 zeta^2 k tau_M) gives that loop the damping ratio zeta, and
keeps the delayed discrete loop's torsional modes (61/75 Hz) as damped as without it (test_smc.py).

The per-period work is compiled kernels (loco_core.jit) over a state row and a parameter array
(layouts below), as pi_slip's; controller.py's law dispatch calls them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from loco_core.jit import kernel
from loco_core.params import LocoParameters
from loco_core.traction import max_motor_torque
from loco_slip_control.plant import V_SMAX, rigid_body_gain

# Layout of a state row and of the parameter array (smc_parameters) the kernels take.
REACTION, INTEGRAL = range(2)
STATE_SIZE = 2
K_SWITCH, DELTA, K_INTEGRAL, INTEGRAL_LIMIT, WHEEL_PER_MOTOR, INV_K, INTEGRAL_ON = range(7)


@dataclass(frozen=True)
class SMCDesign:
    """The sliding-mode law's constants, derived from the plant by smc_design (SI units).

    K: switching gain, N m (the largest torque the switching term applies).
    delta: boundary layer of (2.17) in slip velocity, m/s (delta / v_hat in slip ratio).
    boundary_gain: K / delta, N m per m/s: the law's proportional gain inside the layer.
    tau_I: time constant of the integral variant, s (dI/dt = K / tau_I f).
    natural_frequency: omega_n of the layer's linear loop with the motor lag, rad/s.
    adhesion_torque_error: the bound on T_L - T_L_hat the switching term must dominate, N m.
    k: rigid-wheelset gain r R / J, m/s^2 per N m.
    integral: the integral variant.
    """

    K: float
    delta: float
    boundary_gain: float
    tau_I: float
    natural_frequency: float
    adhesion_torque_error: float
    k: float
    integral: bool


def smc_design(
    params: LocoParameters,
    *,
    integral: bool = False,
    reaching_time_s: float = 0.5,
    damping_ratio: float = 1.0 / math.sqrt(2.0),
    adhesion_force_error_N: float = 500.0,
    slip_resolution_mps: float = 0.0,
    v_smax: float = V_SMAX,
) -> SMCDesign:
    """K, delta and tau_I of the sliding-mode law from the wheelset and motor parameters.

    1. Boundary-layer gain. Inside |sigma| < delta the law is T = T_L_hat - (K/delta) sigma, and with
       the motor lag the slip loop is tau_M sigma'' + sigma' + k K_b sigma = 0 (K_b = K / delta): a
       damping ratio zeta needs K_b = 1 / (4 zeta^2 k tau_M) (2622 N m per m/s for zeta = 1/sqrt(2)).
       A narrower layer (a larger K_b) rings at the lag's frequency and, with the estimator's delay,
       takes damping from the lightly damped 61/75 Hz torsional modes: that is chattering.
    2. Switching gain. The equivalent control leaves the adhesion torque error dT = (r/R) dF_a
       (dF_a: the estimator's adhesion force error outside transients; default 500 N, twice the
       seed's 250 N of Section 4.8). Reaching from sigma = v_smax ((5.10a): 1 m/s) to the layer at
       the rate v_smax / reaching_time_s needs k (K f(v_smax) - dT) >= v_smax / reaching_time_s, with
       f(v_smax) = v_smax / (v_smax + K / K_b):
           K = A / (1 - A / (K_b v_smax)),   A = dT + v_smax / (k reaching_time_s).
       reaching_time_s defaults to the fast PI set's 0.5 s settling time (5.20).
    3. Boundary layer: delta = max(K / K_b, 3 slip_resolution_mps): wide enough for the lag (1.) and
       for the estimate's slip-velocity noise not to switch the sign (the noise bound is inactive
       with the project's sensors: docs/controller.md).
    4. Integral variant: the integral's corner 1/tau_I a fifth of omega_n = sqrt(k K_b / tau_M), so it
       removes the residual offset dT / K_b without taking damping from the layer's loop.
    """
    if not (math.isfinite(reaching_time_s) and reaching_time_s > 0.0):
        raise ValueError(f"smc.reaching_time_s: must be a finite number > 0, got {reaching_time_s!r}")
    if not (math.isfinite(damping_ratio) and 0.0 < damping_ratio <= 2.0):
        raise ValueError(f"smc.damping_ratio: must be in (0, 2], got {damping_ratio!r}")
    if not (math.isfinite(adhesion_force_error_N) and adhesion_force_error_N >= 0.0):
        raise ValueError(f"smc.adhesion_force_error_N: must be a finite number >= 0, got {adhesion_force_error_N!r}")
    k = rigid_body_gain(params)
    tau_m = params.traction.tau_M
    wheel_per_motor = params.geometry.r / params.traction.R
    boundary_gain = 1.0 / (4.0 * damping_ratio**2 * k * tau_m)  # 1.
    torque_error = wheel_per_motor * adhesion_force_error_N
    demand = torque_error + v_smax / (k * reaching_time_s)  # 2.
    if demand >= boundary_gain * v_smax:
        raise ValueError(
            f"smc: no boundary layer reaches v_smax = {v_smax} m/s within {reaching_time_s} s "
            f"at damping ratio {damping_ratio}: lengthen reaching_time_s"
        )
    K = demand / (1.0 - demand / (boundary_gain * v_smax))
    delta = max(K / boundary_gain, 3.0 * slip_resolution_mps)  # 3.
    omega_n = math.sqrt(k * K / delta / tau_m)
    tau_i = 5.0 / omega_n  # 4.
    if K > max_motor_torque(params.traction, params.geometry):
        raise ValueError(f"smc: switching gain {K:.0f} N m above the motor's maximum torque")
    return SMCDesign(
        K=K,
        delta=delta,
        boundary_gain=K / delta,
        tau_I=tau_i,
        natural_frequency=omega_n,
        adhesion_torque_error=torque_error,
        k=k,
        integral=bool(integral),
    )


def smc_parameters(params: LocoParameters, design: SMCDesign) -> NDArray[np.float64]:
    """The parameter array smc_step reads (layout K_SWITCH ... INTEGRAL_ON)."""
    out = np.zeros(7)
    out[K_SWITCH], out[DELTA] = design.K, design.delta
    out[K_INTEGRAL], out[INTEGRAL_LIMIT] = design.K / design.tau_I, design.K
    out[WHEEL_PER_MOTOR], out[INV_K] = params.geometry.r / params.traction.R, 1.0 / design.k
    out[INTEGRAL_ON] = 1.0 if design.integral else 0.0
    return out


@kernel
def sliding_variable(slip_ratio: float, reference: float, velocity: float) -> float:
    """sigma = v_hat (lambda_hat - lambda_R): the surface (2.16) in slip velocity (m/s), as (5.15)."""
    return velocity * (slip_ratio - reference)


@kernel
def switching(sigma: float, delta: float) -> float:
    """f(sigma) = sigma / (|sigma| + delta) (2.17): -1 < f < 1, f(+-delta) = +-1/2."""
    return sigma / (abs(sigma) + delta)


@kernel
def load_torque(wheel_per_motor: float, inv_k: float, adhesion_force: float, acceleration: float) -> float:
    """T_L_hat = (r / R) F_a_hat + a_hat / k, N m: the motor torque that holds the slip velocity (the equivalent
    control of the rigid wheelset)."""
    return wheel_per_motor * adhesion_force + acceleration * inv_k


@kernel
def smc_step(
    state: NDArray[np.float64],
    parameters: NDArray[np.float64],
    dt: float,
    slip_ratio: float,
    reference: float,
    velocity: float,
    upper: float,
    adhesion_force: float,
    acceleration: float,
) -> float:
    """One period of the law (module docstring): T_react in [0, upper]; updates state in place.

    The slip inputs are finite (the caller checks); a non-finite adhesion force or acceleration
    (no equivalent control) holds the reaction as smc_hold does.
    """
    upper = upper if upper > 0.0 else 0.0
    load = load_torque(parameters[WHEEL_PER_MOTOR], parameters[INV_K], adhesion_force, acceleration)
    if not math.isfinite(load):
        return smc_hold(state, upper)
    f = switching(sliding_variable(slip_ratio, reference, velocity), parameters[DELTA])  # (2.16), (2.17)
    u = upper - load + parameters[K_SWITCH] * f + state[INTEGRAL]  # T_c - T
    t = u if u < upper else upper
    t = t if t > 0.0 else 0.0
    if parameters[INTEGRAL_ON] != 0.0:
        step = dt * parameters[K_INTEGRAL] * f
        if not ((u <= 0.0 and step < 0.0) or (u >= upper and step > 0.0)):  # conditional integration
            limit = parameters[INTEGRAL_LIMIT]
            value = state[INTEGRAL] + step
            state[INTEGRAL] = limit if value > limit else (-limit if value < -limit else value)
    state[REACTION] = t
    return t


@kernel
def smc_hold(state: NDArray[np.float64], upper: float) -> float:
    """Fallback (estimate unusable): the reaction held, clipped to the new ceiling; the integral frozen."""
    upper = upper if upper > 0.0 else 0.0
    t = state[REACTION] if state[REACTION] < upper else upper
    state[REACTION] = t
    return t
