"""Full estimator (Section 4.4): longitudinal, vertical, pitch and reduced wheelset dynamics.

State (4.35), 38:
    [v_V, z_V, z_B1, z_B2, theta_V, theta_B1, theta_B2, F_a11, F_a12, F_a21, F_a22, F_C,
     dz_V, dz_B1, dz_B2, dtheta_V, dtheta_B1, dtheta_B2, x_red11 (5), x_red12, x_red21, x_red22].
Input u = [sin(beta_hat), cos(beta_hat), T_M11..T_M22]; (4.37) f_Full = G u.
Outputs (4.40) with p = [theta_V, dtheta_V]:
    [dv_V/dt, v_V, theta_V, dtheta_V, omega_M11..omega_M22].
Q (4.41) = diag[10 x7, 1e12 x5, 10 x6, 1 x20]; R (4.42) = diag[5, 10, 20, 20, 1 x4]; by default the
coupler force's entry is simplified.coupler_noise_intensity (n_axles^2 x 1e12, docs/estimator.md).

Vertical and pitch rows: loco_estimator.pitch (the derivation is there and in docs/estimator.md).
"""

from __future__ import annotations

import numpy as np

from loco_core import AXLES
from loco_core.params import LocoParameters
from loco_core.suspension import VERTICAL_PITCH, deflection_rows, primary_vertical_elements

from loco_estimator.core import EstimatorConfig, SteadyStateEstimator, detectable_subsets
from loco_estimator.gate import max_adhesion_force
from loco_estimator.kalman import LinearModel
from loco_estimator.pitch import N_VP, max_body_pitch, static_body_pitch, vertical_pitch_matrices
from loco_estimator.reduction import ReducedWheelset, reduce_wheelset
from loco_estimator.simplified import (
    INPUT_NAMES,
    N_RED,
    Q_FORCE,
    coupler_noise_intensity,
    derived_output_rows,
    static_normal_forces,
)

I_V = 0  # index of v_V
I_Q = slice(1, 7)  # z, theta
I_F = slice(7, 12)  # F_a11..F_a22, F_C
I_DQ = slice(12, 18)  # dz, dtheta
WHEELSET_OFFSET = 18


def full_model(
    params: LocoParameters, reduced: ReducedWheelset, *, coupler_noise_all_axles: bool = True
) -> LinearModel:
    """(A_Full, B_Full, C_Full, D_Full, Q_Full, R_Full) of (4.35)-(4.46) with u = [sin, cos, T_M (4)].

    coupler_noise_all_axles: the coupler force's process noise as coupler_noise_intensity (else the seed's).
    """
    m_L = params.masses.locomotive
    g = params.environment.g
    n = 1 + 2 * N_VP + 5 + 4 * N_RED
    A = np.zeros((n, n))
    B = np.zeros((n, 6))
    A[I_V, I_F] = [1.0 / m_L] * 4 + [-1.0 / m_L]  # (4.36a) first row
    B[I_V, 0] = -g
    M, K, C, G_F, G_u = vertical_pitch_matrices(params)
    M_inv = np.linalg.inv(M)
    A[I_Q, I_DQ] = np.eye(N_VP)  # (4.29)
    A[I_DQ, I_Q] = -M_inv @ K
    A[I_DQ, I_DQ] = -M_inv @ C
    A[I_DQ, I_F] = M_inv @ G_F  # F columns of (4.27)
    B[I_DQ] = M_inv @ G_u
    for a in range(4):
        block = slice(WHEELSET_OFFSET + N_RED * a, WHEELSET_OFFSET + N_RED * (a + 1))
        A[block, block] = reduced.A_red
        A[block, 7 + a] = reduced.A_estFa
        B[block, 2 + a] = reduced.B_red[:, 3]
    Cm = np.zeros((8, n))
    D = np.zeros((8, 6))
    Cm[0] = A[0]  # (4.46a)
    D[0] = B[0]  # (4.46b)
    Cm[1, I_V] = 1.0
    Cm[2, 4] = 1.0  # theta_V
    Cm[3, 15] = 1.0  # dtheta_V
    for a in range(4):
        Cm[4 + a, WHEELSET_OFFSET + N_RED * a : WHEELSET_OFFSET + N_RED * (a + 1)] = reduced.C_red[0]
    Q = np.diag(
        [10.0] * 7
        + [Q_FORCE] * 4
        + [coupler_noise_intensity(params, coupler_noise_all_axles)]
        + [10.0] * 6
        + [1.0] * 20
    )  # (4.41)
    R = np.diag([5.0, 10.0, 20.0, 20.0] + [1.0] * 4)  # (4.42)
    states = (
        ("v_V",)
        + VERTICAL_PITCH
        + tuple(f"F_a{a}" for a in AXLES)
        + ("F_C",)
        + tuple(f"d{name}" for name in VERTICAL_PITCH)
        + tuple(f"x_red{a}_{k}" for a in AXLES for k in range(N_RED))
    )
    outputs = ("dv_V", "v_V", "theta_V", "dtheta_V") + tuple(f"omega_M{a}" for a in AXLES)
    return LinearModel(A=A, B=B, C=Cm, D=D, Q=Q, R=R, state_names=states, input_names=INPUT_NAMES, output_names=outputs)


def full_normal_force_rows(params: LocoParameters, n: int) -> np.ndarray:
    """F_N = N [x; u] (4 x (n + 6)) of (4.52)-(4.53)."""
    m, geo, g = params.masses, params.geometry, params.environment.g
    Kf, Cf = deflection_rows(primary_vertical_elements(params), VERTICAL_PITCH)  # F_Pij (4.53)
    L_M = geo.L_MP + geo.L_MW
    N = np.zeros((4, n + 6))
    N[:, I_Q] = Kf
    N[:, I_DQ] = Cf
    N[:, n + 1] = (geo.L_MP / L_M * m.m_MH + m.m_WW) * g  # cos(beta) term of (4.52)
    N[np.arange(4), n + 2 + np.arange(4)] = 1.0 / L_M  # T_Mij / (L_MP + L_MW)
    return N


class FullEstimator(SteadyStateEstimator):
    """The seed's full estimator (Section 4.4.5), discrete at the PCC period."""

    ROW_ACCEL = 0
    ROW_RADAR = 1
    PITCH_ROWS = (2, 3)
    MOTOR_ROWS = (4, 5, 6, 7)
    FORCE_SLICE = slice(7, 11)
    COUPLER_INDEX = 11
    WHEELSET_OFFSET = WHEELSET_OFFSET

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
        model = full_model(params, reduced, coupler_noise_all_axles=config.coupler_noise_all_axles)
        H = np.vstack(
            [
                derived_output_rows(params, model, reduced, WHEELSET_OFFSET),
                full_normal_force_rows(params, model.n_states),
            ]
        )
        # the suspension modes are stable, so dropping the accelerometer and/or the IMU pitch rows keeps
        # the pair detectable; radar or an encoder lost -> zeroed gain columns (see kalman.DiscreteKalman)
        subsets = detectable_subsets(8, ((self.ROW_ACCEL,), self.PITCH_ROWS))
        self._vp = vertical_pitch_matrices(params)
        # the IMU is aligned at installation to read zero at rest on level track (the body's static pitch
        # then is level_body_pitch); the model's theta_V is absolute: p = [beta_IMU - beta_hat + this, dtheta_V]
        self.level_body_pitch = static_body_pitch(self._vp)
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
        beta = self.rail_angle
        x = np.zeros(self.n)
        x[I_V] = velocity
        x[7:11] = force
        x[11] = force.sum() - m_L * (accel + g * np.sin(beta))
        # suspension at its static equilibrium: K q = G_F F + G_u u
        _, K, _, G_F, G_u = self._vp
        u = np.concatenate([[np.sin(beta), np.cos(beta)], torque])
        x[I_Q] = np.linalg.solve(K, G_F @ x[I_F] + G_u @ u)
        x[WHEELSET_OFFSET:] = x_red.ravel()
        return x
