"""Shared fixtures for the slip-control tests (seed Chapter 5)."""

import pytest

from loco_core.params import load_parameters
from loco_slip_control.plant import wheelset_plant
from loco_slip_control.reference import build_reference_tables


@pytest.fixture(scope="session")
def params():
    return load_parameters()


@pytest.fixture(scope="session")
def plant(params):
    return wheelset_plant(params)


@pytest.fixture(scope="session")
def tables(params):
    return build_reference_tables(params)
