"""Observability (4.39) of the estimation models."""

import numpy as np

from loco_estimator.full import full_model
from loco_estimator.observability import is_observable, observability_matrix, unobservable_directions
from loco_estimator.simplified import simplified_model


def test_simplified_model_is_observable(params, reduced):
    model = simplified_model(params, reduced)
    assert is_observable(model.A, model.C)
    # (4.39) as written agrees on a small model: one wheelset estimator (4.15) observed through omega_M
    observability = observability_matrix(reduced.A_est, reduced.C_est)
    assert np.linalg.matrix_rank(observability) == 6 and is_observable(reduced.A_est, reduced.C_est)


def test_simplified_needs_radar_and_every_encoder(params, reduced):
    model = simplified_model(params, reduced)
    assert unobservable_directions(model.A, np.delete(model.C, 1, axis=0)) == [0j]  # v_V without radar
    assert not is_observable(model.A, np.delete(model.C, 2, axis=0))  # an encoder lost
    assert is_observable(model.A, np.delete(model.C, 0, axis=0))  # accelerometer optional


def test_full_model_is_detectable_and_only_antisymmetric_bogie_pitch_is_unobservable(params, reduced):
    """The seed claims observability with p = [theta_V, dtheta_V] (4.40). In the model rebuilt here
    the two identical bogies pitching in opposite directions exert no net force or moment on the
    body (L_V11 - L_V12 = -(L_V21 - L_V22)), so that mode is unobservable from body measurements,
    but it is stable, so the filter exists (detectability)."""
    model = full_model(params, reduced)
    lost = unobservable_directions(model.A, model.C)
    assert len(lost) == 2 and all(lam.real < -0.1 for lam in lost)
    w, V = np.linalg.eig(model.A)
    for lam in lost:
        v = V[:, np.argmin(np.abs(w - lam))].real
        np.testing.assert_allclose(v[5], -v[6], atol=1e-9 * np.max(np.abs(v)))  # theta_B1 = -theta_B2
    # measuring one bogie pitch as well makes it observable
    assert is_observable(model.A, np.vstack([model.C, np.eye(model.n_states)[5]]))
    # without the pitch measurements the suspension is unobservable (the seed: p is needed)
    assert len(unobservable_directions(model.A, np.delete(model.C, [2, 3], axis=0))) > len(lost)
