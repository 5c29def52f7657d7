"""Per-wheelset rolling-radius errors (wear) in the simulator: an exact change of coordinates, zero changes nothing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from loco_core.errors import ConfigError
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario, scenario_from_mapping
from loco_sim.model import TrainModel
from loco_sim.simulator import Simulator

SEC5_6 = CONFIG_DIR / "scenarios" / "sec5_6.yaml"


def _scenario(**changes):
    data = yaml.safe_load(SEC5_6.read_text())
    data.update({"noise": {}, **changes})
    return scenario_from_mapping(data, "test")


def test_zero_error_is_the_nominal_model():
    nominal = load_scenario(SEC5_6)
    explicit = _scenario(wheel_radius_error=[0.0] * 4, noise=yaml.safe_load(SEC5_6.read_text())["noise"])
    assert explicit.parameters() == nominal.parameters()
    a, b = TrainModel(nominal.parameters()), TrainModel(explicit.parameters())
    for name in ("A", "B_u", "B_F", "observe", "mass_vector"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def _drive(sim: Simulator, periods: int, torque: float) -> list:
    truths = []
    for _ in range(periods):
        truths.append(sim.truth())
        sim.step(np.full(4, torque))
    return truths


def test_a_uniform_error_equals_a_larger_nominal_radius():
    """All four wheelsets worn alike by e is the seed's model with r (1 + e): the same motion, other coordinates.

    Same equations, so the difference is round-off only; the wheel angles differ by the factor 1 + e
    (the worn model's wheel angle is scaled so that r phi' is the surface speed)."""
    e = 0.01
    worn = _scenario(wheel_radius_error=[e] * 4, initial_velocity_mps=5.0)
    nominal_params = worn.parameters()
    bigger = dataclasses.replace(
        nominal_params,
        wheel_radius_error=(0.0,) * 4,
        geometry=dataclasses.replace(nominal_params.geometry, r=nominal_params.geometry.r * (1 + e)),
    )
    a = _drive(Simulator(worn), 600, 6000.0)  # 0.6 s, enough torque to creep into the nonlinear range
    b = _drive(Simulator(worn, params=bigger), 600, 6000.0)
    for ta, tb in zip(a, b):
        for name in ("velocity", "motor_velocity", "slip_velocity", "wheel_surface_velocity"):
            assert np.allclose(getattr(ta, name), getattr(tb, name), rtol=1e-9, atol=1e-9), name
        assert np.allclose(ta.adhesion_force, tb.adhesion_force, rtol=1e-7, atol=1e-4)
        assert np.allclose(ta.wheel_left_velocity, (1 + e) * tb.wheel_left_velocity, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs([t.slip_velocity for t in a])) > 1e-3  # the contact did work


def test_one_worn_wheelset_rolls_with_a_faster_motor():
    """Rolling without slip at v: a wheelset on r (1 + e) turns its motor at R v / (r (1 + e))."""
    e = -0.01
    sim = Simulator(_scenario(wheel_radius_error=[0.0, 0.0, 0.0, e], initial_velocity_mps=5.0))
    p = sim.params
    truth = sim.truth()
    expected = 5.0 * p.traction.R / p.geometry.r
    assert truth.motor_velocity[:3] == pytest.approx([expected] * 3, rel=1e-12)
    assert truth.motor_velocity[3] == pytest.approx(expected / (1 + e), rel=1e-12)
    assert truth.slip_velocity == pytest.approx([0.0] * 4, abs=1e-12)
    assert truth.wheel_surface_velocity == pytest.approx([5.0] * 4, rel=1e-12)


@pytest.mark.slow
def test_the_estimator_keeps_the_nominal_radius():
    """With all wheels 1 % larger, the estimator, which knows only r, reads the wheels' surface speed from the
    encoders as r omega: 1 / (1 + e) of the true one. Without wear its surface speed is exact to 1e-6 in this
    noise-free run; with it, the bias is -e / (1 + e) to within 1 % of e."""
    from loco_offline.closed_loop import OfflineLoop

    e = 0.01
    bias = {}
    for error in (0.0, e):
        sc = _scenario(
            wheel_radius_error=[error] * 4,
            duration_s=1.0,
            initial_velocity_mps=5.0,
            notch=[{"t": 0.0, "notch": 3}],
            adhesion=[{"t": 0.0, "level": "dry"}],
            controller={"kind": "none"},
            estimator={"kind": "simplified"},
        )
        rec = OfflineLoop(sc).run()
        tail = slice(500, None)
        true_surface = np.array([t.wheel_surface_velocity for t in rec.truths])[tail]
        seen = np.array([x.wheel_surface_velocity for x in rec.estimates["simplified"]])[tail]
        bias[error] = float(np.mean(seen / true_surface - 1.0))
    assert abs(bias[0.0]) < 1e-6
    assert bias[e] == pytest.approx(-e / (1 + e), abs=0.01 * e)


def test_bad_radius_errors_are_one_line():
    with pytest.raises(ConfigError, match=r"test: wheel_radius_error: expected 4 fractions"):
        _scenario(wheel_radius_error=[0.01])
    with pytest.raises(ConfigError, match=r"wheel_radius_error\[2\]: must be <= 0.1"):
        _scenario(wheel_radius_error=[0.0, 0.0, 0.5, 0.0])
