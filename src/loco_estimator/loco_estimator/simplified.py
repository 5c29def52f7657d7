"""Simplified estimator (Section 4.5): longitudinal model + four reduced wheelsets, no suspension.

State (4.47), 26: [v_V, F_a11, F_a12, F_a21, F_a22, F_C, x_red11 (5), x_red12, x_red21, x_red22].
Input u = [sin(beta_hat), cos(beta_hat), T_M11..T_M22]; the seed's interface
vector (4.49) is f = [-F_gL sin(beta), T_M11..T_M22] = G u (the cos column is
unused here and kept so both estimators share one input layout).
Outputs (4.48): [dv_V/dt, v_V, omega_M11..omega_M22]; the acceleration row is
(4.44)-(4.46): A[1,:] x + f[1] / m_L.
Q (4.50) = diag[10, 1e12 x5, 1 x20]; R (4.51) = diag[5, 10, 1 x4]; by default the coupler
force's entry is n_axles^2 x 1e12 instead (coupler_noise_intensity, docs/estimator.md).

Normal forces (4.54)-(4.58): pitch-plane statics of the body and of each
bogie with its two wheelsets (m_BWi = m_Bi + 2 m_W, F_gWi = m_BWi g: the
bogie free body of Fig 4.4 carries the wheelsets down to the rail, which is
what makes the four normal forces sum to m_L g cos(beta)).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from loco_core import AXLES
from loco_core.params import LocoParameters

from loco_estimator.core import EstimatorConfig, SteadyStateEstimator, detectable_subsets
from loco_estimator.gate import max_adhesion_force
from loco_estimator.kalman import LinearModel
from loco_estimator.pitch import max_body_pitch
from loco_estimator.reduction import ReducedWheelset, reduce_wheelset

INPUT_NAMES = ("sin_beta", "cos_beta") + tuple(f"T_M{a}" for a in AXLES)
N_RED = 5
Q_FORCE = 1e12
"""N^2/s: the seed's process-noise intensity of each adhesion force (and of F_C) random walk, (4.41), (4.50)."""


def coupler_noise_intensity(params: LocoParameters, all_axles: bool = True) -> float:
    """Process-noise intensity of the coupler-force random walk, N^2/s.

    The seed gives F_C the intensity of one adhesion force (4.50). A train much heavier than the
    locomotive takes the whole change of the locomotive's adhesion force through the coupler
    (F_C = m_T / (m_L + m_T) sum F_a + train resistance, rigid train), and the axles' forces change
    together under a notch step or a change of rail condition: the intensity of sum F_a is then
    n_axles^2 Q_FORCE, the bound used with `all_axles` (docs/estimator.md).
    """
    return Q_FORCE * (params.traction.n_axles**2 if all_axles else 1)


def simplified_model(
    params: LocoParameters, reduced: ReducedWheelset, *, coupler_noise_all_axles: bool = True
) -> LinearModel:
    """(A, B, C, D, Q, R) of (4.47)-(4.51) with u = [sin beta, cos beta, T_M (4)].

    coupler_noise_all_axles: the coupler force's process noise as coupler_noise_intensity (else the seed's).
    """
    m_L = params.masses.locomotive
    g = params.environment.g
    n = 6 + 4 * N_RED
    A = np.zeros((n, n))
    B = np.zeros((n, 6))
    A[0, 1:5] = 1.0 / m_L  # (4.18)
    A[0, 5] = -1.0 / m_L
    B[0, 0] = -g  # -F_gL sin(beta) / m_L
    for a in range(4):
        block = slice(6 + N_RED * a, 6 + N_RED * (a + 1))
        A[block, block] = reduced.A_red  # (4.15a)
        A[block, 1 + a] = reduced.A_estFa
        B[block, 2 + a] = reduced.B_red[:, 3]  # (4.15b)
    C = np.zeros((6, n))
    D = np.zeros((6, 6))
    C[0] = A[0]  # (4.46a), first row
    D[0] = B[0]  # (4.46b): f[1] / m_L
    C[1, 0] = 1.0
    for a in range(4):
        C[2 + a, 6 + N_RED * a : 6 + N_RED * (a + 1)] = reduced.C_red[0]
    Q = np.diag(
        [10.0] + [Q_FORCE] * 4 + [coupler_noise_intensity(params, coupler_noise_all_axles)] + [1.0] * 20
    )  # (4.50)
    R = np.diag([5.0, 10.0] + [1.0] * 4)  # (4.51)
    states = (
        ("v_V",)
        + tuple(f"F_a{a}" for a in AXLES)
        + ("F_C",)
        + tuple(f"x_red{a}_{k}" for a in AXLES for k in range(N_RED))
    )
    outputs = ("dv_V", "v_V") + tuple(f"omega_M{a}" for a in AXLES)
    return LinearModel(A=A, B=B, C=C, D=D, Q=Q, R=R, state_names=states, input_names=INPUT_NAMES, output_names=outputs)


def simplified_normal_forces(
    params: LocoParameters,
    a_V: float | np.ndarray,
    F_a: ArrayLike,
    F_C: float | np.ndarray,
    sin_beta: float | np.ndarray,
    cos_beta: float | np.ndarray,
) -> np.ndarray:
    """F_N11..F_N22 of (4.55)-(4.58b) (broadcasts; F_a has the axles on its last axis)."""
    e, m, g = params.estimation_geometry, params.masses, params.environment.g
    F_a = np.asarray(F_a, dtype=float)
    H_VT = params.geometry.H_VT  # Table B.7: body CoG to traction rods
    F_gV = m.m_V * g
    L = e.L_VT1 + e.L_VT2
    F_Tz = [
        (-H_VT * m.m_V * a_V - e.H_CT * F_C - H_VT * F_gV * sin_beta + e.L_VT2 * F_gV * cos_beta) / L,  # (4.55)
        (H_VT * m.m_V * a_V + e.H_CT * F_C + H_VT * F_gV * sin_beta + e.L_VT1 * F_gV * cos_beta) / L,  # (4.56)
    ]
    out = []
    for i, m_B in enumerate((m.m_B1, m.m_B2)):
        m_BW = m_B + 2.0 * m.m_W
        F_gW = m_BW * g
        F_Tx = F_a[..., 2 * i] + F_a[..., 2 * i + 1] - m_BW * (a_V + g * sin_beta)  # (4.57)
        L1 = L2 = e.L_BN
        common = F_Tz[i] + F_gW * cos_beta
        moment = e.H_BR * m_BW * a_V + e.H_TR * F_Tx + e.H_BR * F_gW * sin_beta
        out.append((L2 * common - moment) / (L1 + L2))  # (4.58a)
        out.append((L1 * common + moment) / (L1 + L2))  # (4.58b)
    return np.stack(np.broadcast_arrays(*out), axis=-1)


def static_normal_forces(params: LocoParameters) -> np.ndarray:
    """F_N11..F_N22 at rest on level track (4.55)-(4.58): the axle loads without traction."""
    return simplified_normal_forces(params, 0.0, np.zeros(4), 0.0, 0.0, 1.0)


def _normal_force_rows(params: LocoParameters, model: LinearModel) -> np.ndarray:
    """F_N = N [x; u] (4 x (n + m)): (4.55)-(4.58) with a_V from the acceleration row (4.45)."""
    n, m = model.n_states, model.B.shape[1]
    # simplified_normal_forces is linear in w = [a_V, F_a (4), F_C, sin, cos]: evaluate on unit vectors
    W = np.eye(8)
    N_w = simplified_normal_forces(params, W[:, 0], W[:, 1:5], W[:, 5], W[:, 6], W[:, 7]).T  # 4 x 8
    accel_row = np.concatenate([model.C[0], model.D[0]])
    E = np.zeros((8, n + m))
    E[0] = accel_row
    E[1:6, 1:6] = np.eye(5)  # F_a11..F_a22, F_C
    E[6, n + 0] = 1.0  # sin(beta)
    E[7, n + 1] = 1.0  # cos(beta)
    rows: np.ndarray = N_w @ E
    return rows


def derived_output_rows(
    params: LocoParameters, model: LinearModel, reduced: ReducedWheelset, wheelset_offset: int
) -> np.ndarray:
    """H (5 x (n + m)) of [a_V (4.45), v_dL11..v_dL22 (4.17)] on [x_k|k; u_k]."""
    n, m = model.n_states, model.B.shape[1]
    H = np.zeros((5, n + m))
    H[0, :n] = model.C[0]
    H[0, n:] = model.D[0]
    for a in range(4):
        start = wheelset_offset + N_RED * a
        H[1 + a, start : start + N_RED] = reduced.C_red[1]
    return H


class SimplifiedEstimator(SteadyStateEstimator):
    """The seed's preferred estimator (Section 4.5.2), discrete at the PCC period.

    >>> est = SimplifiedEstimator(load_parameters(), dt=1e-3)   # doctest: +SKIP
    >>> estimate = est.step(measurements)                        # doctest: +SKIP
    """

    ROW_ACCEL = 0
    ROW_RADAR = 1
    PITCH_ROWS = ()
    MOTOR_ROWS = (2, 3, 4, 5)
    FORCE_SLICE = slice(1, 5)
    COUPLER_INDEX = 5
    WHEELSET_OFFSET = 6

    def __init__(
        self,
        params: LocoParameters,
        dt: float = 1e-3,
        *,
        config: EstimatorConfig | None = None,
        reduced: ReducedWheelset | None = None,
    ):
        config = EstimatorConfig(dt=dt) if config is None else config
        reduced = reduce_wheelset(params) if reduced is None else reduced
        model = simplified_model(params, reduced, coupler_noise_all_axles=config.coupler_noise_all_axles)
        H = np.vstack(
            [derived_output_rows(params, model, reduced, self.WHEELSET_OFFSET), _normal_force_rows(params, model)]
        )
        # detectable without the accelerometer; radar or an encoder lost -> zeroed columns (see kalman)
        subsets = detectable_subsets(6, ((self.ROW_ACCEL,),))
        static = static_normal_forces(params)
        force = max_adhesion_force(params, static)
        super().__init__(
            params,
            model,
            reduced,
            H,
            subsets,
            config,
            max_force_step=force,
            max_body_pitch=max_body_pitch(params, force),
            static_normal_forces=static,
        )

    def _initial_state(self, velocity: float, omega: np.ndarray, torque: np.ndarray, accel: float) -> np.ndarray:
        force, x_red = self._wheelset_initial_states(omega, torque)
        m_L = self.params.masses.locomotive
        g = self.params.environment.g
        x = np.zeros(self.n)
        x[0] = velocity
        x[1:5] = force
        x[5] = force.sum() - m_L * (accel + g * np.sin(self.rail_angle))  # (4.18) solved for F_C
        x[6:] = x_red.ravel()
        return x
