"""Shared scenario builders for the simulator tests."""

from __future__ import annotations

import math

import pytest

from loco_core.scenario import scenario_from_mapping

ONE_DEGREE = math.radians(1.0)


def make_scenario(**overrides):
    data = {
        "name": "test",
        "duration_s": 1.0,
        "pcc_rate_hz": 1000.0,
        "initial_velocity_mps": 0.0,
        "rail_angle_rad": ONE_DEGREE,
        "notch": [{"t": 0.0, "notch": 2}],
        "adhesion": [{"t": 0.0, "level": "low"}],
        "seed": 3,
    }
    data.update(overrides)
    return scenario_from_mapping(data, "<test>")


@pytest.fixture
def scenario_factory():
    return make_scenario
