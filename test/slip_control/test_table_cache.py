"""The process-wide cache of the pseudo-static peak tables (reference.cached_reference_tables)."""

import dataclasses

import numpy as np

from loco_slip_control.controller import ControllerConfig, make_controller
from loco_slip_control.reference import build_reference_tables, cached_reference_tables

SMALL = {"v_max": 5.0, "dv": 0.5, "n_loads": 3}  # a small grid: the test is about the cache, not the tables


def test_cached_tables_equal_a_fresh_build_and_are_built_once(params):
    first = cached_reference_tables(params, **SMALL)
    fresh = build_reference_tables(params, **SMALL)
    for name in ("velocity", "wheel_load", "lambda_peak", "mu_peak"):
        np.testing.assert_array_equal(getattr(first, name), getattr(fresh, name))
    assert first.level_names == fresh.level_names
    assert cached_reference_tables(params, **SMALL) is first
    # equal parameters loaded again (a new, equal object) hit the same entry
    assert cached_reference_tables(dataclasses.replace(params), **SMALL) is first
    # what the tables do not read (the simulator's wheel wear) does not split the cache
    worn = dataclasses.replace(params, wheel_radius_error=(0.01, 0.0, 0.0, -0.01))
    assert cached_reference_tables(worn, **SMALL) is first


def test_cache_rebuilds_when_parameters_or_grid_differ(params):
    first = cached_reference_tables(params, **SMALL)
    other_curve = dataclasses.replace(params, polach=dataclasses.replace(params.polach, C1=0.9 * params.polach.C1))
    changed = cached_reference_tables(other_curve, **SMALL)
    assert changed is not first
    assert not np.array_equal(changed.lambda_peak, first.lambda_peak)  # the curves moved, so did the peaks
    np.testing.assert_array_equal(changed.lambda_peak, build_reference_tables(other_curve, **SMALL).lambda_peak)
    heavier = dataclasses.replace(params, masses=dataclasses.replace(params.masses, m_V=1.1 * params.masses.m_V))
    assert not np.array_equal(cached_reference_tables(heavier, **SMALL).wheel_load, first.wheel_load)
    finer = cached_reference_tables(params, **dict(SMALL, dv=0.25))
    assert finer is not first and finer.velocity.size == 2 * first.velocity.size - 1


def test_controllers_share_the_cached_tables(params):
    config = ControllerConfig(
        kind="seed", table_v_max=SMALL["v_max"], table_dv=SMALL["dv"], table_n_loads=SMALL["n_loads"]
    )
    a = make_controller(params, 1e-3, config)
    b = make_controller(params, 1e-3, dataclasses.replace(config, kind="robust"))
    assert a.tables is b.tables is cached_reference_tables(params, **SMALL)


def test_tables_come_back_from_disk_equal(params, tmp_path, monkeypatch):
    """A new process (the in-process cache emptied) reads the file the first build wrote, bit for bit."""
    import loco_slip_control.reference as reference

    monkeypatch.setattr(reference, "table_file", lambda key: tmp_path / "t.npz")
    monkeypatch.setattr(reference, "_TABLE_CACHE", {})
    first = cached_reference_tables(params, **SMALL)
    assert (tmp_path / "t.npz").is_file()
    monkeypatch.setattr(reference, "_TABLE_CACHE", {})
    monkeypatch.setattr(reference, "build_reference_tables", lambda *a, **k: (_ for _ in ()).throw(AssertionError))
    again = cached_reference_tables(params, **SMALL)
    assert again is not first and again.level_names == first.level_names
    for name in ("velocity", "wheel_load", "lambda_peak", "mu_peak"):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
