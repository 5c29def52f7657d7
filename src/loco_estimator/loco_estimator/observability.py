"""Observability of the estimation models (4.39).

`observability_matrix` is (4.39) as written. Its rank is a poor numerical
test for the 38-state full model (eigenvalues from 0 to 1.2e4 rad/s: the
powers A^k span hundreds of decades), so `is_observable` uses the
equivalent Popov-Belevitch-Hautus test, rank [lambda I - A; C] = n at every
eigenvalue lambda of A, in equilibrated coordinates.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sl


def observability_matrix(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """O = [C; C A; ...; C A^(n-1)] (4.39)."""
    blocks = [C]
    for _ in range(A.shape[0] - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


def unobservable_directions(A: np.ndarray, C: np.ndarray, rtol: float = 1e-11) -> list[complex]:
    """Eigenvalues of A at which the PBH matrix [lambda I - A; C] loses rank (empty if observable)."""
    n = A.shape[0]
    # equilibrate (similarity with a diagonal T leaves observability unchanged)
    _, (scale, _perm) = sl.matrix_balance(A, permute=False, separate=True)
    A_b = A * scale[None, :] / scale[:, None]
    C_b = C * scale[None, :]
    C_b = C_b / np.maximum(np.linalg.norm(C_b, axis=1, keepdims=True), 1e-300)
    norm = max(np.linalg.norm(A_b, 2), 1.0)
    lost = []
    for lam in np.unique(np.round(np.linalg.eigvals(A_b), 9)):
        pbh = np.vstack([lam * np.eye(n) - A_b, C_b * norm])
        s = np.linalg.svd(pbh, compute_uv=False)
        if s[-1] <= rtol * s[0]:
            lost.append(complex(lam))
    return lost


def is_observable(A: np.ndarray, C: np.ndarray, rtol: float = 1e-11) -> bool:
    """PBH test of (4.39): True when no eigenvalue of A is unobservable through C."""
    return not unobservable_directions(A, C, rtol)
