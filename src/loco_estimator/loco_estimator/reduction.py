"""Wheelset estimation model of Section 4.2: minimal realisation, balanced truncation, adhesion state.

Steps (equation numbers of the seed):

1. (4.1)-(4.4): the five-mass wheelset state space x_w = [q_w; dq_w] with
   inputs f_w = [-r F_aL, -r F_aR, 0, T_M] and outputs [omega_M, v_dL].
2. (4.5): minimal realisation (SLICOT's TB01PD, which python-control's
   ``minreal`` calls, tol 1e-4). The
   absolute-angle integrator is unobservable from velocity outputs; 8 -> 7.
3. (4.6)-(4.9): ordered real Schur form Q A_min Q^T = [[A11, A12], [0, A22]]
   with the stable eigenvalues first, then the Sylvester equation
   A11 X - X A22 + A12 = 0 decouples the remaining integrator A22 (= 0).
4. (4.10)-(4.11): square-root balanced truncation of the stable part G_sec to
   order four; (4.12) bounds the H-infinity error by twice the sum of the
   discarded Hankel singular values.
5. (4.13): the integrator is appended again; (4.14)-(4.15): the summed
   adhesion force F_a = F_aL + F_aR (F_aL = F_aR = F_a / 2) becomes a state
   with dF_a/dt = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg as sl

from loco_core.params import LocoParameters
from loco_core.wheelset import output_matrix, wheelset_state_space

MINREAL_TOL = 1e-4
"""Tolerance of (4.5): TB01PD's default keeps the ~1e-11 rad/s rigid-body pole (8 states)."""
REDUCED_ORDER = 4
"""Order of the balanced truncation (4.11)."""
STABLE_MARGIN = 1e-6
"""rad/s: eigenvalues with real part below -STABLE_MARGIN go to A11 in (4.6)."""


@dataclass(frozen=True)
class ReducedWheelset:
    """The matrices of (4.5)-(4.15) for one wheelset.

    A_min, B_min, C_min: minimal realisation (4.5), 7 states.
    A11, B1, C1: the stable part G_sec (4.10); A_int, B_int, C_int: its truncation (4.11).
    A_red (5x5), B_red (5x4), C_red (2x5): reduced model (4.13), rows of C_red [omega_M, v_dL].
    A_est (6x6), B_est (6x1), C_est (1x6): estimation model (4.15), state [x_red; F_a].
    A_estFa (5,): the F_a column of (4.15a).
    hsv: Hankel singular values of G_sec, descending.
    """

    A_min: np.ndarray
    B_min: np.ndarray
    C_min: np.ndarray
    A11: np.ndarray
    B1: np.ndarray
    C1: np.ndarray
    A_int: np.ndarray
    B_int: np.ndarray
    C_int: np.ndarray
    A_red: np.ndarray
    B_red: np.ndarray
    C_red: np.ndarray
    A_est: np.ndarray
    B_est: np.ndarray
    C_est: np.ndarray
    A_estFa: np.ndarray
    hsv: np.ndarray

    @property
    def truncation_bound(self) -> float:
        """Right side of (4.12): 2 * sum of the discarded Hankel singular values."""
        return 2.0 * float(np.sum(self.hsv[REDUCED_ORDER:]))


def minimal_realisation(params: LocoParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(4.5): minreal of (A_w, B_w, C_w, 0) by SLICOT's TB01PD, called the way python-control's `minreal` calls
    it (B and C padded to max(inputs, outputs)), without importing python-control (half a second of start-up)."""
    from slycot import tb01pd

    A_w, B_w = wheelset_state_space(params)
    C_w = output_matrix(params)
    n, m, p = A_w.shape[0], B_w.shape[1], C_w.shape[0]
    B = np.zeros((n, max(m, p)))
    B[:, :m] = B_w
    C = np.zeros((max(m, p), n))
    C[:p] = C_w
    A, B, C, order = tb01pd(n, m, p, np.array(A_w, dtype=float), B, C, tol=MINREAL_TOL)
    return A[:order, :order].copy(), B[:order, :m].copy(), C[:p, :order].copy()


def separate_integrator(
    A: np.ndarray, B: np.ndarray, C: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(4.6)-(4.9): block-diagonalise A into the stable part and the integrator.

    Returns (A11, A22, B1, B2, C1, C2) of Abar = V Q A Q^T V^-1, Bbar = V Q B, Cbar = C Q^T V^-1.
    """
    T, Z, n_stable = sl.schur(A, output="real", sort=lambda re, im: re < -STABLE_MARGIN)
    Q = Z.T  # scipy: A = Z T Z^T, the seed's Q A Q^T = T
    A11, A12, A22 = T[:n_stable, :n_stable], T[:n_stable, n_stable:], T[n_stable:, n_stable:]
    # A11 X - X A22 + A12 = 0, i.e. solve_sylvester(A11, -A22, -A12) (Bartels-Stewart)
    X = sl.solve_sylvester(A11, -A22, -A12)
    n = A.shape[0]
    V = np.eye(n)
    V[:n_stable, n_stable:] = -X
    V_inv = np.eye(n)
    V_inv[:n_stable, n_stable:] = X
    A_bar = V @ T @ V_inv
    B_bar = V @ Q @ B
    C_bar = C @ Q.T @ V_inv
    return (
        A_bar[:n_stable, :n_stable],
        A_bar[n_stable:, n_stable:],
        B_bar[:n_stable],
        B_bar[n_stable:],
        C_bar[:, :n_stable],
        C_bar[:, n_stable:],
    )


def gramians(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Controllability and observability Gramians: A Wc + Wc A^T + B B^T = 0, A^T Wo + Wo A + C^T C = 0."""
    Wc = sl.solve_continuous_lyapunov(A, -B @ B.T)
    Wo = sl.solve_continuous_lyapunov(A.T, -C.T @ C)
    return 0.5 * (Wc + Wc.T), 0.5 * (Wo + Wo.T)


def hankel_singular_values(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """sigma_i = sqrt(lambda_i(Wc Wo)), descending (4.10)."""
    Wc, Wo = gramians(A, B, C)
    return np.sort(np.sqrt(np.abs(np.linalg.eigvals(Wc @ Wo))))[::-1]


def balanced_truncation(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, order: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Square-root balanced truncation (4.11); returns (A_r, B_r, C_r, hsv)."""
    Wc, Wo = gramians(A, B, C)
    Lc = _psd_factor(Wc)
    Lo = _psd_factor(Wo)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    S = np.diag(s[:order] ** -0.5)
    T_left = S @ U[:, :order].T @ Lo.T  # z = T_left x
    T_right = Lc @ Vt[:order].T @ S  # x ~ T_right z
    return T_left @ A @ T_right, T_left @ B, C @ T_right, s


def _psd_factor(W: np.ndarray) -> np.ndarray:
    """L with W = L L^T for a symmetric positive (semi)definite W."""
    try:
        return np.linalg.cholesky(W)
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(W)
        factor: np.ndarray = v * np.sqrt(np.clip(w, 0.0, None))
        return factor


def reduce_wheelset(params: LocoParameters) -> ReducedWheelset:
    """Build the reduced wheelset estimation model (4.5)-(4.15)."""
    A_min, B_min, C_min = minimal_realisation(params)
    A11, _A22, B1, B2, C1, C2 = separate_integrator(A_min, B_min, C_min)
    A_int, B_int, C_int, hsv = balanced_truncation(A11, B1, C1, REDUCED_ORDER)
    n = REDUCED_ORDER + 1
    A_red = np.zeros((n, n))
    A_red[:REDUCED_ORDER, :REDUCED_ORDER] = A_int  # A22 = 0 exactly (4.8): the rigid-body integrator
    B_red = np.vstack([B_int, B2])
    C_red = np.hstack([C_int, C2])
    r = params.geometry.r  # r_L = r_R = r
    A_estFa = 0.5 * (-r * B_red[:, 0] - r * B_red[:, 1])  # (4.15a)
    A_est = np.zeros((n + 1, n + 1))
    A_est[:n, :n] = A_red
    A_est[:n, n] = A_estFa
    B_est = np.concatenate([B_red[:, 3], [0.0]])[:, None]  # (4.15b)
    C_est = np.concatenate([C_red[0], [0.0]])[None, :]  # (4.15c)
    return ReducedWheelset(
        A_min=A_min,
        B_min=B_min,
        C_min=C_min,
        A11=A11,
        B1=B1,
        C1=C1,
        A_int=A_int,
        B_int=B_int,
        C_int=C_int,
        A_red=A_red,
        B_red=B_red,
        C_red=C_red,
        A_est=A_est,
        B_est=B_est,
        C_est=C_est,
        A_estFa=A_estFa,
        hsv=hsv,
    )


def frequency_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """G(j omega) = C (j omega I - A)^-1 B for each omega; shape (len(omega), p, m)."""
    n = A.shape[0]
    eye = np.eye(n)
    return np.stack([C @ np.linalg.solve(1j * w * eye - A, B) for w in np.asarray(omega, dtype=float)])


def hinf_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray, *, n_grid: int = 4000) -> float:
    """H-infinity norm of a stable (A, B, C, 0) by a frequency sweep of the largest singular value.

    The sweep is log-spaced over [1e-3, 1e2] x (largest |eigenvalue|), with the
    system's modal frequencies added, and refined around the best grid point by
    golden-section search (the resonances are lightly damped and narrow).
    """
    eig = np.linalg.eigvals(A)
    w_max = 100.0 * float(np.max(np.abs(eig)))
    grid = np.concatenate([np.logspace(np.log10(w_max) - 5.0, np.log10(w_max), n_grid), np.abs(eig.imag), [0.0]])
    grid = np.unique(grid)

    def gain(w: float) -> float:
        return float(np.linalg.svd(C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B), compute_uv=False)[0])

    values = np.array([gain(w) for w in grid])
    i = int(np.argmax(values))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    invphi = (np.sqrt(5.0) - 1.0) / 2.0
    best = values[i]
    for _ in range(80):
        m1, m2 = hi - invphi * (hi - lo), lo + invphi * (hi - lo)
        g1, g2 = gain(m1), gain(m2)
        best = max(best, g1, g2)
        if g1 < g2:
            lo = m1
        else:
            hi = m2
    return float(best)


def truncation_error_hinf(model: ReducedWheelset) -> float:
    """|| G_sec - G_int ||_inf (4.12), numerically."""
    A = sl.block_diag(model.A11, model.A_int)
    B = np.vstack([model.B1, model.B_int])
    C = np.hstack([model.C1, -model.C_int])
    return hinf_norm(A, B, C)


@dataclass(frozen=True)
class BodeData:
    """Fig 4.2: T_M -> omega_M of the minimal realisation (4.5) and the reduced model (4.13)."""

    frequency_hz: np.ndarray
    magnitude_db_min: np.ndarray
    phase_deg_min: np.ndarray
    magnitude_db_red: np.ndarray
    phase_deg_red: np.ndarray


def bode_data(model: ReducedWheelset, frequency_hz: np.ndarray | None = None) -> BodeData:
    """Frequency responses of Fig 4.2 (input T_M = column 4, output omega_M = row 1)."""
    if frequency_hz is None:
        frequency_hz = np.logspace(0, 3.5, 2000)
    w = 2.0 * np.pi * np.asarray(frequency_hz, dtype=float)
    g_min = frequency_response(model.A_min, model.B_min[:, 3:4], model.C_min[0:1], w)[:, 0, 0]
    g_red = frequency_response(model.A_red, model.B_red[:, 3:4], model.C_red[0:1], w)[:, 0, 0]
    return BodeData(
        frequency_hz=np.asarray(frequency_hz, dtype=float),
        magnitude_db_min=20.0 * np.log10(np.abs(g_min)),
        phase_deg_min=np.degrees(np.unwrap(np.angle(g_min))),
        magnitude_db_red=20.0 * np.log10(np.abs(g_red)),
        phase_deg_red=np.degrees(np.unwrap(np.angle(g_red))),
    )


def plot_bode(model: ReducedWheelset, path: Path | str) -> Path:
    """Write Fig 4.2 (Bode plot of T_M -> omega_M, minimal vs reduced) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = bode_data(model)
    fig, (ax_mag, ax_phase) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 5.5))
    ax_mag.semilogx(data.frequency_hz, data.magnitude_db_min, label="minimal realisation (4.5), 7 states")
    ax_mag.semilogx(data.frequency_hz, data.magnitude_db_red, "--", label="reduced (4.13), 5 states")
    ax_mag.set_ylabel("|omega_M / T_M| (dB)")
    ax_mag.legend()
    ax_mag.grid(True, which="both", alpha=0.3)
    ax_phase.semilogx(data.frequency_hz, data.phase_deg_min)
    ax_phase.semilogx(data.frequency_hz, data.phase_deg_red, "--")
    ax_phase.set_ylabel("phase (deg)")
    ax_phase.set_xlabel("frequency (Hz)")
    ax_phase.grid(True, which="both", alpha=0.3)
    fig.suptitle("Fig 4.2: motor torque to motor angular velocity")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
