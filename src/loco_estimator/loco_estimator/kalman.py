"""Continuous estimation models and their discrete steady-state Kalman filters.

The seed designs Kalman-Bucy filters (4.38)-(4.43) for

    dx/dt = A x + B u + w,    E[w w^T] = Q delta(t)
    y     = C x + D u + v,    E[v v^T] = R delta(t)

The PCC samples at period dt, so the filters here are their discrete
equivalents (method, see docs/estimator.md):

* exact zero-order-hold discretisation (the PCC holds the torque over a period):
  expm([[A, B], [0, 0]] dt) = [[Phi, Gamma], [0, I]];
* process noise by Van Loan: expm([[-A, Q], [0, A^T]] dt) = [[., F12], [0, F22]],
  Phi = F22^T, Q_d = Phi F12 (= integral_0^dt e^{A s} Q e^{A^T s} ds);
* measurement noise R_d = R / dt (a continuous white noise of intensity R
  averaged over one period), so that K_d / dt -> K_c as dt -> 0;
* the discrete steady-state gain from the discrete ARE (scipy
  solve_discrete_are on the dual pair (Phi^T, C^T)); filter form
  K = P C^T (C P C^T + R_d)^-1 with P the steady prior covariance.

Per sample the filter is one matrix-vector product,

    [x_k|k ; x_k+1|k] = M [x_k|k-1 ; u_k ; y_k],
    M = [[I - K C, -K D, K], [Phi (I - K C), Gamma - Phi K D, Phi K]],

with M precomputed for every subset of valid measurement rows; step_product is
that product, compiled (loco_core.jit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
import scipy.linalg as sl

from loco_core.jit import kernel


@dataclass(frozen=True)
class LinearModel:
    """A continuous estimation model with its noise intensities (seed notation)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]

    def __post_init__(self) -> None:
        n, m, p = self.A.shape[0], self.B.shape[1], self.C.shape[0]
        expected = {"A": (n, n), "B": (n, m), "C": (p, n), "D": (p, m), "Q": (n, n), "R": (p, p)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name}: expected shape {shape} instead of {getattr(self, name).shape}")
        for names, size, what in (
            (self.state_names, n, "state"),
            (self.input_names, m, "input"),
            (self.output_names, p, "output"),
        ):
            if len(names) != size:
                raise ValueError(f"expected {size} {what} names instead of {len(names)}")

    @property
    def n_states(self) -> int:
        n: int = self.A.shape[0]
        return n


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: (Phi, Gamma) = (e^{A dt}, int_0^dt e^{A s} ds B)."""
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = B
    E = sl.expm(aug * dt)
    return E[:n, :n], E[:n, n:]


def van_loan(A: np.ndarray, Q: np.ndarray, dt: float) -> np.ndarray:
    """Q_d = int_0^dt e^{A s} Q e^{A^T s} ds by Van Loan's method.

    Q is normalised by its largest entry first (Q_d is linear in Q) so that
    the seed's 1e12 intensities do not inflate the scaling of expm.
    """
    n = A.shape[0]
    scale = float(np.max(np.abs(Q))) or 1.0
    aug = np.zeros((2 * n, 2 * n))
    aug[:n, :n] = -A
    aug[:n, n:] = Q / scale
    aug[n:, n:] = A.T
    E = sl.expm(aug * dt)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:] * scale
    symmetric: np.ndarray = 0.5 * (Qd + Qd.T)
    return symmetric


def continuous_gain(A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kalman-Bucy steady state (4.43): A P + P A^T - P C^T R^-1 C P + Q = 0, K = P C^T R^-1."""
    S = _state_scaling(Q)
    P_s = sl.solve_continuous_are((A * S[None, :] / S[:, None]).T, (C * S[None, :]).T, Q / np.outer(S, S), R)
    P = P_s * np.outer(S, S)
    return P @ C.T @ np.linalg.inv(R), 0.5 * (P + P.T)


def discrete_gain(Phi: np.ndarray, C: np.ndarray, Qd: np.ndarray, Rd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Discrete steady state: P = Phi (P - P C^T (C P C^T + Rd)^-1 C P) Phi^T + Qd; K = P C^T (C P C^T + Rd)^-1."""
    S = _state_scaling(Qd)
    Phi_s = Phi * S[None, :] / S[:, None]
    C_s = C * S[None, :]
    P_s = sl.solve_discrete_are(Phi_s.T, C_s.T, Qd / np.outer(S, S), Rd)
    P = P_s * np.outer(S, S)
    P = 0.5 * (P + P.T)
    K = P @ C.T @ np.linalg.inv(C @ P @ C.T + Rd)
    return K, P


def _state_scaling(Q: np.ndarray) -> np.ndarray:
    """Diagonal state scaling x = S x_s that brings the process-noise intensities to order one.

    The seed's Q spans 1 to 1e12 (forces in N next to velocities in m/s);
    the Riccati solvers are far better conditioned in scaled coordinates.
    """
    d: np.ndarray = np.sqrt(np.abs(np.diag(Q)))
    d[d == 0.0] = 1.0
    return d


def kalman_bucy_matrix(model: LinearModel, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Kalman-Bucy filter (4.38) as an LTI system in (u, y): dx/dt = (A - K C) x + [B - K D, K] [u; y]."""
    A_f = model.A - K @ model.C
    B_f = np.hstack([model.B - K @ model.D, K])
    return A_f, B_f


@kernel
def step_product(M_T: NDArray[np.float64], z: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """out = M z for M given as its transpose M_T (contiguous): the sample's one matrix-vector product.

    Column by column, so that the inner loop runs over independent rows (vectorised without
    reassociating a sum); each row's sum keeps the order of z.
    """
    out[:] = 0.0
    for j in range(z.size):
        zj = z[j]
        for i in range(out.size):
            out[i] += M_T[j, i] * zj


class DiscreteKalman:
    """Steady-state discrete Kalman filter of a LinearModel at period dt, with per-row-subset gains.

    `gain_subsets` lists the boolean row masks whose pair (Phi, C_rows) is
    detectable; each gets its own discrete-ARE gain. Any other row mask uses
    the gain of the smallest listed superset with the columns of the missing
    rows set to zero (the missing rows are skipped: prediction only in the
    directions they would have corrected). All masks are precomputed.
    """

    def __init__(self, model: LinearModel, dt: float, gain_subsets: list[np.ndarray]):
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.model = model
        self.dt = float(dt)
        n, m, p = model.A.shape[0], model.B.shape[1], model.C.shape[0]
        self.n, self.m, self.p = n, m, p
        self.Phi, self.Gamma = zoh(model.A, model.B, dt)
        self.Qd = van_loan(model.A, model.Q, dt)
        self.Rd = model.R / dt
        self.gains: dict[tuple[bool, ...], np.ndarray] = {}
        for subset in gain_subsets:
            rows = np.asarray(subset, dtype=bool)
            K_rows, _ = discrete_gain(self.Phi, model.C[rows], self.Qd, self.Rd[np.ix_(rows, rows)])
            K = np.zeros((n, p))
            K[:, rows] = K_rows
            self.gains[tuple(bool(b) for b in rows)] = K
        self.K = self.gains[tuple([True] * p)]
        self.step_matrices = [self._step_matrix(self._gain_for_mask(mask)) for mask in range(2**p)]

    def mask_rows(self, mask: int) -> np.ndarray:
        """Boolean rows of an integer mask (bit i = output row i valid)."""
        return np.array([(mask >> i) & 1 == 1 for i in range(self.p)])

    def _gain_for_mask(self, mask: int) -> np.ndarray:
        rows = self.mask_rows(mask)
        supersets = [key for key in self.gains if all(k or not r for k, r in zip(key, rows))]
        key = min(supersets, key=sum)
        K = self.gains[key].copy()
        K[:, ~rows] = 0.0
        return K

    def _step_matrix(self, K: np.ndarray) -> np.ndarray:
        """M of the module docstring for gain K."""
        model = self.model
        I_KC = np.eye(self.n) - K @ model.C
        top = np.hstack([I_KC, -K @ model.D, K])
        bottom = np.hstack([self.Phi @ I_KC, self.Gamma - self.Phi @ K @ model.D, self.Phi @ K])
        return np.ascontiguousarray(np.vstack([top, bottom]))

    def error_dynamics(self, mask: int) -> np.ndarray:
        """Prior-error transition (I - K C) ... of the prediction: Phi (I - K_mask C)."""
        M = self.step_matrices[mask]
        return M[self.n :, : self.n]
