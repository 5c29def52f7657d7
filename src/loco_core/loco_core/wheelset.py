"""Five-mass wheelset rotational model (3.23)-(3.27), Appendix A.4, and its state space (4.1).

Displacements q = [theta_L, theta_R, theta_G, theta_M] (3.25); the pinion is
lumped into the gear wheel through the gear ratio R (3.24). The interface
force vector is f = [-r_L F_aL, -r_R F_aR, 0, T_M] (3.27).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from loco_core.params import LocoParameters

N_DOF = 4


@dataclass(frozen=True)
class WheelsetMatrices:
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray


def wheelset_matrices(params: LocoParameters) -> WheelsetMatrices:
    """M_rot, C_rot, K_rot of (A.14)-(A.16)."""
    i, k, c, R = params.inertias, params.stiffness, params.damping, params.traction.R
    M = np.diag([i.I_L, i.I_R, i.I_G + R**2 * i.I_P, i.I_M])

    def coupling(e1: float, e2: float, e3: float) -> np.ndarray:
        return np.array(
            [
                [e1, 0.0, -e1, 0.0],
                [0.0, e2, -e2, 0.0],
                [-e1, -e2, e1 + e2 + R**2 * e3, -R * e3],
                [0.0, 0.0, -R * e3, e3],
            ]
        )

    return WheelsetMatrices(M=M, C=coupling(c.c_1, c.c_2, c.c_3), K=coupling(k.k_1, k.k_2, k.k_3))


def wheelset_state_space(params: LocoParameters) -> tuple[np.ndarray, np.ndarray]:
    """A_w (8x8), B_w (8x4) of (4.1a) with x_w = [q_w; dq_w/dt] and input f_w of (4.3), via (3.5)."""
    m = wheelset_matrices(params)
    m_inv = np.linalg.inv(m.M)
    A = np.block([[np.zeros((N_DOF, N_DOF)), np.eye(N_DOF)], [-m_inv @ m.K, -m_inv @ m.C]])
    B = np.vstack([np.zeros((N_DOF, N_DOF)), m_inv])
    return A, B


def output_matrix(params: LocoParameters) -> np.ndarray:
    """C_w of (4.4): rows omega_M and v_dL = r_L omega_L."""
    C = np.zeros((2, 2 * N_DOF))
    C[0, 7] = 1.0
    C[1, 4] = params.geometry.r
    return C


def torsional_frequencies_hz(params: LocoParameters) -> NDArray[np.float64]:
    """Undamped torsional natural frequencies (Hz), ascending; the rigid-body mode is dropped."""
    m = wheelset_matrices(params)
    eigenvalues = np.linalg.eigvals(np.linalg.solve(m.M, m.K)).real
    frequencies: NDArray[np.float64] = np.sort(np.sqrt(eigenvalues[eigenvalues > 1e-6])) / (2 * np.pi)
    return frequencies
