"""Short-horizon model-predictive slip controller (seed Sections 2.5.7, 5.7, 6.2): kind 'mpc'.

Per axle, on a model reduced from the project's own wheelset and motor models:

    x = [sigma, T_M - T_L],   u = T - T_L                          deviations from the equilibrium
    d sigma / dt = k (T_M - T_L)                                    rigid wheelset, k = r R / J (rigid_body_gain)
    tau_M dT_M / dt = T - T_M                                       motor lag (Table B.8)

sigma = v_hat (lambda_hat - lambda_R) is the slip-velocity error of (5.15) (the sliding variable of
smc.py), T_L = (r/R) F_a + a/k the load torque (smc.load_torque, from the estimator's adhesion force
and acceleration) and T_M the drive's applied torque (the PCC's torque feedback; without one, this
model's prediction from the last command). The adhesion slope is zero in the model: the design point
is the pseudo-static peak, where the slip dynamics are the rigid wheelset's integrator (G_new (5.19)
at low frequency); the margin of kind 'robust' keeps the reference on the rising side, where the
slope only adds damping. The model is discretised exactly (zero-order hold) at the PCC period.

Cost, in the scaled units of (5.10) (Bryson: sigma over v_smax = 1 m/s, torque over T_Mmax):

    J = sum_{i<N} (sigma_i / v_smax)^2 + (u_i / T_Mmax)^2  +  x_N' P x_N

with P the discrete Riccati solution of the same weights, so that while no bound is active the first
move is the infinite-horizon LQ feedback exactly (test_mpc.py checks it against scipy's DARE and
python-control's dlqr). Constraints on the absolute command T_i = u_i + T_L:

    0 <= T_i <= T_c                    (the ceiling of kind 'robust'; the PI's bounds)
    |T_i - T_{-1}| <= (i + 1) r dt     (rate limit r, N m/s; T_{-1} the last period's command)

The rate limit enters as the box it spans from the last command (the set each move can reach),
so the QP keeps simple bounds; the applied command (i = 0) meets it exactly, and where a falling
ceiling leaves no overlap, the ceiling wins (the driver's notch passes at once, as in every kind).
The default r = T_Mmax / tau_M: no faster than the drive can follow a full step; faster steps only
excite the 61/75 Hz torsional modes.

QP: condensed, z = U / T_Mmax (N moves), min 1/2 z' H z + z' (F x0) within the box; H and F are
precomputed, H is well conditioned (its condition number is below 2 for N <= 40: the torque weight
dominates each move), so accelerated projected gradient (FISTA) with step 1 / lambda_max(H), warm
started from the last solution shifted by one period, converges in a few iterations. Its step is a
compiled kernel (loco_core.jit) over a state row and a parameter array (layouts below).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
import scipy.linalg

from loco_core.jit import kernel
from loco_core.params import LocoParameters
from loco_core.traction import max_motor_torque
from loco_slip_control.plant import V_SMAX, rigid_body_gain
from loco_slip_control.smc import REACTION as SMC_REACTION
from loco_slip_control.smc import load_torque, sliding_variable, smc_hold

# Layout of a state row: the reaction, the last command T_{-1}, the predicted applied torque, then the
# last solution z (N entries, the warm start).
REACTION, LAST_COMMAND, PREDICTED_TORQUE, SOLUTION = range(4)
assert REACTION == SMC_REACTION  # mpc_hold holds the reaction with smc_hold
# Layout of the parameter array (mpc_parameters): scalars, then H (N x N) and F (N x 2) row by row.
(
    HORIZON,
    WHEEL_PER_MOTOR,
    INV_K,
    RATE_STEP,
    GRADIENT_STEP,
    ITERATIONS,
    TOLERANCE,
    LAG_DECAY,
    TORQUE_SCALE,
    SLIP_SCALE,
    MATRICES,
) = range(11)


@dataclass(frozen=True)
class MPCModel:
    """The reduced per-axle model and the condensed QP (scaled units; see module docstring).

    A, B: the ZOH discretisation at dt of x = [sigma / v_smax, (T_M - T_L) / T_Mmax], z = u / T_Mmax.
    P: terminal weight (discrete Riccati). K_lq: the LQ gain of the same weights (u = -K_lq x, scaled).
    H, F: the condensed cost 1/2 z' H z + z' F x0 over the horizon. lipschitz: lambda_max(H).
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: float
    P: np.ndarray
    K_lq: np.ndarray
    H: np.ndarray
    F: np.ndarray
    lipschitz: float
    horizon: int
    dt: float
    k: float
    torque_scale: float
    slip_scale: float
    tau_M: float


def mpc_model(params: LocoParameters, dt: float, horizon: int, *, v_smax: float = V_SMAX) -> MPCModel:
    """The reduced model of the module docstring discretised at dt, its LQ weights, P and the condensed QP."""
    if not (isinstance(horizon, int) and 1 <= horizon <= 200):
        raise ValueError(f"mpc.horizon: must be a whole number in 1..200, got {horizon!r}")
    k = rigid_body_gain(params)
    tau_m = params.traction.tau_M
    t_max = max_motor_torque(params.traction, params.geometry)
    a_c = np.array([[0.0, k * t_max / v_smax], [0.0, -1.0 / tau_m]])
    b_c = np.array([[0.0], [1.0 / tau_m]])
    block = scipy.linalg.expm(np.block([[a_c, b_c], [np.zeros((1, 3))]]) * dt)  # exact ZOH
    A, B = block[:2, :2], block[:2, 2:]
    Q = np.diag([1.0, 0.0])
    R = 1.0
    P = scipy.linalg.solve_discrete_are(A, B, Q, np.array([[R]]))
    K_lq = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)[0]
    # condensed prediction x_i = A^i x0 + sum_j A^(i-1-j) B z_j, i = 1..N
    n = horizon
    S_x = np.zeros((2 * n, 2))
    S_u = np.zeros((2 * n, n))
    power = np.eye(2)
    impulse = [B]
    for _ in range(1, n):
        impulse.append(A @ impulse[-1])
    for i in range(n):
        power = A @ power
        S_x[2 * i : 2 * i + 2] = power
        for j in range(i + 1):
            S_u[2 * i : 2 * i + 2, j : j + 1] = impulse[i - j]
    weights = np.kron(np.eye(n), Q)
    weights[-2:, -2:] = P
    H = S_u.T @ weights @ S_u + R * np.eye(n)
    F = S_u.T @ weights @ S_x
    H = 0.5 * (H + H.T)
    lipschitz = float(np.linalg.eigvalsh(H)[-1])
    return MPCModel(
        A=A,
        B=B,
        Q=Q,
        R=R,
        P=P,
        K_lq=K_lq,
        H=H,
        F=F,
        lipschitz=lipschitz,
        horizon=n,
        dt=float(dt),
        k=k,
        torque_scale=t_max,
        slip_scale=v_smax,
        tau_M=tau_m,
    )


def mpc_parameters(
    params: LocoParameters, model: MPCModel, *, rate_limit: float | None, iterations: int, tolerance: float
) -> np.ndarray:
    """The parameter array mpc_step reads (layout HORIZON ... MATRICES, then H and F)."""
    n = model.horizon
    rate = model.torque_scale / model.tau_M if rate_limit is None else float(rate_limit)
    out = np.zeros(MATRICES + n * n + 2 * n)
    out[HORIZON] = n
    out[WHEEL_PER_MOTOR], out[INV_K] = params.geometry.r / params.traction.R, 1.0 / model.k
    out[RATE_STEP] = rate * model.dt
    out[GRADIENT_STEP] = 1.0 / model.lipschitz
    out[ITERATIONS], out[TOLERANCE] = iterations, tolerance
    out[LAG_DECAY] = math.exp(-model.dt / model.tau_M)
    out[TORQUE_SCALE], out[SLIP_SCALE] = model.torque_scale, model.slip_scale
    out[MATRICES : MATRICES + n * n] = model.H.ravel()
    out[MATRICES + n * n :] = model.F.ravel()
    return out


def mpc_state(horizon: int) -> NDArray[np.float64]:
    """One axle's state row, reset: no reaction, no last command yet (NaN), no prediction."""
    state = np.zeros(SOLUTION + horizon)
    state[LAST_COMMAND] = math.nan
    state[PREDICTED_TORQUE] = math.nan
    return state


@kernel
def solve_box_qp(
    p: NDArray[np.float64],
    x0: float,
    x1: float,
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    z: NDArray[np.float64],
    work: NDArray[np.float64],
) -> int:
    """min 1/2 z' H z + z' F x within lower <= z <= upper (H, F in p), from z (warm start) in place: FISTA.

    work: scratch of 3 N. Returns the iterations used.
    """
    n = int(p[HORIZON])
    h0 = MATRICES
    f0 = MATRICES + n * n
    step = p[GRADIENT_STEP]
    linear = work[0:n]
    y = work[n : 2 * n]
    previous = work[2 * n : 3 * n]
    for i in range(n):
        linear[i] = p[f0 + 2 * i] * x0 + p[f0 + 2 * i + 1] * x1
        z[i] = lower[i] if z[i] < lower[i] else (upper[i] if z[i] > upper[i] else z[i])
        y[i] = z[i]
    t = 1.0
    used = 0
    for it in range(int(p[ITERATIONS])):
        used = it + 1
        change = 0.0
        for i in range(n):
            previous[i] = z[i]
        for i in range(n):
            g = linear[i]
            row = h0 + i * n
            for j in range(n):
                g += p[row + j] * y[j]
            value = y[i] - step * g
            value = lower[i] if value < lower[i] else (upper[i] if value > upper[i] else value)
            z[i] = value
            d = abs(value - previous[i])
            change = d if d > change else change
        t_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        momentum = (t - 1.0) / t_next
        for i in range(n):
            y[i] = z[i] + momentum * (z[i] - previous[i])
        t = t_next
        if change < p[TOLERANCE]:
            break
    return used


@kernel
def mpc_step(
    state: NDArray[np.float64],
    p: NDArray[np.float64],
    dt: float,
    slip_ratio: float,
    reference: float,
    velocity: float,
    upper: float,
    adhesion_force: float,
    acceleration: float,
    applied: float,
    work: NDArray[np.float64],
) -> float:
    """One period of the MPC on one axle: T_react = T_c - T_0 in [0, upper]; updates state in place.

    The slip inputs are finite (the caller checks); without a finite adhesion force or acceleration
    (no equilibrium) the reaction holds as mpc_hold does. applied: the drive's torque feedback (NaN:
    use the model's prediction). work: scratch of 5 N.
    """
    upper = upper if upper > 0.0 else 0.0
    load = load_torque(p[WHEEL_PER_MOTOR], p[INV_K], adhesion_force, acceleration)
    if not math.isfinite(load):
        return mpc_hold(state, upper)
    n = int(p[HORIZON])
    scale = p[TORQUE_SCALE]
    torque = applied if math.isfinite(applied) else state[PREDICTED_TORQUE]
    if not math.isfinite(torque):
        torque = upper - state[REACTION]
    last = state[LAST_COMMAND] if math.isfinite(state[LAST_COMMAND]) else torque
    x0 = sliding_variable(slip_ratio, reference, velocity) / p[SLIP_SCALE]
    x1 = (torque - load) / scale
    lower = work[3 * n : 4 * n]
    upper_z = work[4 * n : 5 * n]
    for i in range(n):
        reach = (i + 1) * p[RATE_STEP]
        hi = last + reach
        hi = upper if hi > upper else hi
        lo = last - reach
        lo = 0.0 if lo < 0.0 else lo
        lo = hi if lo > hi else lo  # a falling ceiling below the reachable box: the ceiling wins
        lower[i] = (lo - load) / scale
        upper_z[i] = (hi - load) / scale
    z = state[SOLUTION : SOLUTION + n]
    for i in range(n - 1):  # warm start: the last solution, one period on
        z[i] = z[i + 1]
    solve_box_qp(p, x0, x1, lower, upper_z, z, work)
    t = upper - (load + scale * z[0])  # z[0] within its box: the command meets bounds and rate
    t = 0.0 if t < 0.0 else (upper if t > upper else t)
    state[REACTION] = t
    state[LAST_COMMAND] = upper - t
    state[PREDICTED_TORQUE] = p[LAG_DECAY] * torque + (1.0 - p[LAG_DECAY]) * (upper - t)
    return t


@kernel
def mpc_hold(state: NDArray[np.float64], upper: float) -> float:
    """Fallback (estimate unusable): the reaction held, clipped to the new ceiling (smc_hold: REACTION is the first
    entry of both layouts); the last command follows."""
    t = smc_hold(state, upper)
    state[LAST_COMMAND] = (upper if upper > 0.0 else 0.0) - t
    return t
