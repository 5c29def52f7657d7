"""config/sweeps/robustness.yaml: the four named adhesion levels and continuous conditions, downhill
and uphill grades, speeds up to 20 m/s, +-1 % wear on every axle, paired draws, every case a valid scenario within
the scenario's bounds."""

from __future__ import annotations

import math

from loco_sweep.spec import load_spec
from loco_core.params import CONDITION_RANGE, CONFIG_DIR
from loco_core.scenario import INITIAL_VELOCITY_RANGE_MPS, scenario_from_text

SPEC = load_spec(CONFIG_DIR / "sweeps" / "robustness.yaml")
ONE_DEGREE = math.radians(1.0)


def test_every_case_is_a_scenario_within_its_bounds():
    for case in SPEC.cases:
        scenario = scenario_from_text(case.text, case.id)  # raises naming the key if out of bounds
        assert abs(scenario.rail_angle_rad) <= ONE_DEGREE * (1 + 1e-4)
        assert INITIAL_VELOCITY_RANGE_MPS[0] <= scenario.initial_velocity_mps <= 20.0
        assert len(scenario.wheel_radius_error) == 4 and all(abs(e) <= 0.01 for e in scenario.wheel_radius_error)


def test_the_draws_go_downhill_and_uphill_and_up_to_20_m_s():
    grades = [c.scenario["rail_angle_rad"] for c in SPEC.cases]
    speeds = [c.scenario["initial_velocity_mps"] for c in SPEC.cases]
    assert min(grades) < -0.5 * ONE_DEGREE and max(grades) > 0.5 * ONE_DEGREE
    assert max(speeds) > 15.0 and min(speeds) < 5.0  # beyond the 8 m/s of the sweeps before
    wear = [e for c in SPEC.cases for e in c.scenario["wheel_radius_error"]]
    assert min(wear) < -0.005 and max(wear) > 0.005


def test_every_controller_meets_the_same_draws():
    controllers = SPEC.grid["controller"]
    met: dict[str, int] = {}
    for case in SPEC.cases:
        conditions = repr(sorted((k, v) for k, v in case.factors.items() if k != "controller"))
        met[conditions] = met.get(conditions, 0) + 1
    assert len(met) == 64 and set(met.values()) == {len(controllers)}


def test_the_adhesion_draws_named_levels_and_continuous_conditions():
    entries = [e for c in SPEC.cases for e in c.scenario["adhesion"]]
    assert {e["level"] for e in entries if "level" in e} == {"dry", "wet", "low", "very_low"}
    conditions = [e["condition"] for e in entries if "condition" in e]
    low, high = CONDITION_RANGE
    assert conditions and all(low <= x <= high for x in conditions)
    assert any(x % 1.0 for x in conditions)  # between the named levels
    assert any(x < 0.0 for x in conditions) and any(x > 3.0 for x in conditions)  # and beyond them
    for case in SPEC.cases:  # a start at low or better, as before
        start = case.scenario["adhesion"][0]
        assert start.get("level") in ("dry", "wet", "low") or 1.0 <= start.get("condition", -1.0) <= high
