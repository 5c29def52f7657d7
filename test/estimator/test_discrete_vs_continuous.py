"""The discrete filters track the continuous Kalman-Bucy filters (4.38), (4.43) on the same data."""

import numpy as np
import pytest

from loco_estimator.full import full_model
from loco_estimator.kalman import DiscreteKalman, continuous_gain, kalman_bucy_matrix, zoh
from loco_estimator.simplified import simplified_model

DT = 1e-3
SUB = 20  # fine integration steps per PCC period for the truth and the Kalman-Bucy filter
DURATION = 1.5


def _synthetic_run(model, force_index, coupler_index):
    """Noise-free data of the estimation model itself driven by smooth adhesion and coupler forces.

    The force states are overwritten with prescribed trajectories at each fine step
    (dF/dt = 0 in the model, the truth moves them); T_M is held over each PCC period.
    """
    h = DT / SUB
    n = model.n_states
    Phi_h, Gam_h = zoh(model.A, model.B, h)
    t_fine = np.arange(int(round(DURATION / h)) + 1) * h
    phases = np.array([0.0, 0.5, 1.0, 1.5])

    def forces(t):
        return 15e3 + 5e3 * np.sin(2 * np.pi * 1.0 * t + phases), 20e3 + 8e3 * t

    x = np.zeros(n)
    x[0] = 5.0
    xs, us = [], []
    for t in t_fine:
        fa, fc = forces(t)
        x[force_index] = fa
        x[coupler_index] = fc
        t_hold = np.floor(t / DT + 1e-9) * DT
        fa_hold, _ = forces(t_hold)
        u = np.concatenate(
            [[np.sin(0.0175), np.cos(0.0175)], fa_hold * 0.61 / 6.7647 + 300 * np.sin(2 * np.pi * 3 * t_hold)]
        )
        xs.append(x.copy())
        us.append(u)
        x = Phi_h @ x + Gam_h @ u
    xs, us = np.array(xs), np.array(us)
    ys = xs @ model.C.T + us @ model.D.T
    return t_fine, xs, us, ys, forces


def _run_filters(model, detectable, force_index, coupler_index):
    t_fine, xs, us, ys, forces = _synthetic_run(model, force_index, coupler_index)
    n = model.n_states
    K_c, _ = continuous_gain(model.A, model.C, model.Q, model.R)
    A_f, B_f = kalman_bucy_matrix(model, K_c)
    Phi_f, Gam_f = zoh(A_f, B_f, DT / SUB)
    kf = DiscreteKalman(model, DT, detectable)
    M = kf.step_matrices[2 ** model.C.shape[0] - 1]
    x0 = xs[0].copy()
    x0[force_index] += 2e3  # a common initial error: the transients are compared too
    x0[0] += 0.05
    xc = x0.copy()
    x_prior = x0.copy()
    cont, disc, true = [], [], []
    for k in range(t_fine.size):
        if k % SUB == 0:
            z = np.concatenate([x_prior, us[k], ys[k]])
            out = M @ z
            x_prior = out[n:]
            disc.append(out[:n])
            cont.append(xc.copy())
            true.append(xs[k])
        xc = Phi_f @ xc + Gam_f @ np.concatenate([us[k], ys[k]])
    return np.array(true), np.array(cont), np.array(disc), A_f


@pytest.mark.parametrize("which", ["simplified", "full"])
def test_discrete_filter_tracks_kalman_bucy(params, reduced, which):
    """|x_hat_d - x_hat_c| <= dt (omega_f |x_hat_c - x|_max + |dx/dt|_max) per state group.

    Justification: the discrete gain satisfies K_d = K_c dt (1 + O(omega_f dt))
    (the seed's R is an intensity: R_d = R / dt), so on the same data the two
    estimates differ by the first-order effects of one sample period: a
    relative gain mismatch of order omega_f dt acting on the Kalman-Bucy
    filter's own error, plus a time shift of at most one period acting on the
    rate of change of the truth. omega_f is the closed-loop bandwidth of the
    Kalman-Bucy filter: the largest |eigenvalue| of A - K_c C that the filter
    placed, i.e. not within 1 % of an open-loop eigenvalue (the torsional and
    suspension modes, which the filter leaves in place, are excluded); ~60 rad/s. Each
    first-order effect is bounded by one term of the sum. The coupler force is corrected
    through the accelerometer row (4.44), whose innovation is the error of sum F_a - F_C:
    the mismatch acts on that error, not on F_C's own.
    """
    if which == "simplified":
        model = simplified_model(params, reduced)
        force_index, coupler_index = slice(1, 5), 5
        detectable = [np.ones(6, bool)]
    else:
        model = full_model(params, reduced)
        force_index, coupler_index = slice(7, 11), 11
        detectable = [np.ones(8, bool)]
    true, cont, disc, A_f = _run_filters(model, detectable, force_index, coupler_index)
    eig = np.linalg.eigvals(A_f)
    open_loop = np.linalg.eigvals(model.A)
    moved = [lam for lam in eig if np.min(np.abs(open_loop - lam)) > 0.01 * max(abs(lam), 1.0)]
    omega_f = float(np.max(np.abs(moved)))
    assert 20.0 < omega_f < 200.0
    rate = np.abs(np.diff(true, axis=0)) / DT
    skip = 2  # the initial sample: both filters start from the same x0

    def accelerometer_row_force(x):
        return x[:, force_index].sum(axis=1, keepdims=True) - x[:, [coupler_index]]

    for name, idx in (("velocity", [0]), ("adhesion forces", force_index), ("coupler force", [coupler_index])):
        c = cont[skip:, idx]
        d = disc[skip:, idx]
        kb_error = np.max(np.abs(c - true[skip:, idx]))
        if name == "coupler force":
            kb_error = np.max(np.abs(accelerometer_row_force(cont[skip:]) - accelerometer_row_force(true[skip:])))
        bound = DT * (omega_f * kb_error + np.max(rate[:, idx]))
        diff = np.max(np.abs(d - c))
        assert diff <= bound, f"{which} {name}: |discrete - continuous| = {diff:.4g} > {bound:.4g}"
        # and the discrete filter is a useful estimator in its own right
        assert np.max(np.abs(d[-200:] - true[-200:, idx])) <= np.max(np.abs(c[-200:] - true[-200:, idx])) + bound


def test_step_product_is_the_matrix_vector_product():
    from loco_estimator.kalman import step_product

    rng = np.random.default_rng(3)
    M = rng.standard_normal((41, 38))
    z = rng.standard_normal(38)
    out = np.empty(41)
    step_product(np.ascontiguousarray(M.T), z, out)
    np.testing.assert_allclose(out, M @ z, rtol=1e-12, atol=1e-12)
