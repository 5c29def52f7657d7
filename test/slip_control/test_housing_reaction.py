"""Motor-housing reaction model of (3.40)/(3.44): 'seed' (T_M, the seed's text) or 'geared' (R T_M)."""

import dataclasses

import numpy as np
import pytest

from loco_core.errors import ConfigError
from loco_core.params import CONFIG_DIR, parameters_from_mapping, read_yaml
from loco_sim.model import N_STATES, TORQUE, TrainModel, v_index


@pytest.fixture(scope="module")
def models(params):
    return {kind: TrainModel(dataclasses.replace(params, motor_housing_reaction=kind)) for kind in ("seed", "geared")}


def test_default_is_the_seeds_reaction_and_the_key_is_validated(params):
    assert params.motor_housing_reaction == "seed" and params.housing_reaction_factor == 1.0
    data = dict(read_yaml(CONFIG_DIR / "locomotive.yaml"))
    geared = parameters_from_mapping(dict(data, motor_housing_reaction="geared"), "p.yaml")
    assert geared.housing_reaction_factor == params.traction.R
    with pytest.raises(ConfigError, match=r"p.yaml: motor_housing_reaction: expected one of seed, geared"):
        parameters_from_mapping(dict(data, motor_housing_reaction="axle"), "p.yaml")


def test_seed_option_is_the_seeds_3_40_and_3_44(params, models):
    """'seed': 1 / (L_MP + L_MW) per N m of T_M in F_N (3.44) and in the bogie's heave (3.13b), as written."""
    m = models["seed"]
    lever = params.geometry.L_MP + params.geometry.L_MW
    for a in range(4):
        assert m.normal_rows[a, TORQUE.start + a] == 1.0 / lever
    assert m.A[v_index("z_B1"), TORQUE.start] == -1.0 / lever / params.masses.m_B1


def test_geared_option_scales_exactly_the_housing_terms_by_R(params, models):
    seed, geared = models["seed"], models["geared"]
    R = params.traction.R
    torque_columns = np.zeros(N_STATES, dtype=bool)
    torque_columns[TORQUE] = True
    rows = [v_index(name) for name in ("z_B1", "z_B2", "theta_B1", "theta_B2")]
    np.testing.assert_allclose(
        geared.A[np.ix_(rows, torque_columns)], R * seed.A[np.ix_(rows, torque_columns)], rtol=1e-14
    )
    np.testing.assert_allclose(geared.normal_rows[:, TORQUE], R * seed.normal_rows[:, TORQUE], rtol=1e-14)
    # nothing else moves: the motor's own row (3.23c), the lag (3.39), every other column
    other = np.ones_like(seed.A, dtype=bool)
    other[np.ix_(rows, torque_columns)] = False
    np.testing.assert_array_equal(geared.A[other], seed.A[other])
    np.testing.assert_array_equal(geared.normal_rows[:, ~torque_columns], seed.normal_rows[:, ~torque_columns])
    np.testing.assert_array_equal(geared.gravity_vector(0.01), seed.gravity_vector(0.01))
