"""Shared fixtures: parameters and the reduced wheelset model are built once per session."""

import pytest

from loco_core.params import load_parameters
from loco_estimator.reduction import reduce_wheelset


@pytest.fixture(scope="session")
def params():
    return load_parameters()


@pytest.fixture(scope="session")
def reduced(params):
    return reduce_wheelset(params)
