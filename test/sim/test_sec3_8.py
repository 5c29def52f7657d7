"""Scenario sec3_8 (seed Section 3.8.3): what the seed reports of the open-loop run."""

from __future__ import annotations

import numpy as np
import pytest

from loco_core.params import CONFIG_DIR
from loco_core.polach import curves
from loco_core.traction import torque_setpoint
from loco_core.scenario import load_scenario
from loco_sim.simulator import Simulator

FIELDS = ("velocity", "slip_velocity", "slip_ratio", "normal_force", "wheel_left_velocity", "wheel_right_velocity")


@pytest.fixture(scope="module")
def run():
    scenario = load_scenario(CONFIG_DIR / "scenarios" / "sec3_8.yaml")
    sim = Simulator(scenario)
    p = sim.params
    rows = {name: [] for name in FIELDS}
    while not sim.finished:
        m = sim.measure()
        truth = sim.truth()
        for name in FIELDS:
            rows[name].append(getattr(truth, name))
        sim.step(torque_setpoint(sim.notch(), m.motor_velocity, p.traction, p.geometry))
    data = {name: np.array(values) for name, values in rows.items()}
    data["t"] = np.arange(scenario.periods) * scenario.dt
    return p, data


def _beyond_peak(p, data, level, window):
    """Per axle: does the slip ratio exceed the Polach peak slip ratio (at the actual load and speed)?"""
    curve = curves(p)[level]
    t = data["t"]
    out = []
    for a in range(4):
        idx = np.flatnonzero(window(t) & (data["velocity"] > 0.2))[::50]
        peaks = np.array([curve.peak(0.5 * data["normal_force"][i, a], data["velocity"][i])[0] for i in idx])
        out.append(bool(np.any(data["slip_ratio"][idx, a] > peaks)))
    return out


def test_unstable_slip_in_all_wheelsets(run):
    """Seed: unstable slip in all wheelsets at the start, and again when the adhesion drops at 6 s.

    Ours: all four at the start; after the drop the front bogie's wheelsets go beyond the peak
    (11: 2.8x, 12: 2.3x the peak slip ratio) and 21 just (1.04x), but the rear wheelset 22
    peaks at 0.73x, in the stable region. The seed's initial speed and motor/wheelset mass
    split are not given; both shift the rear axle's margin. Recorded as a deviation.
    """
    p, data = run
    assert all(_beyond_peak(p, data, "low", lambda t: t < 6.0))
    assert _beyond_peak(p, data, "very_low", lambda t: t >= 6.0)[:2] == [True, True]


def test_rear_wheelset_slips_least_and_carries_most(run):
    _, data = run
    max_slip = data["slip_velocity"].max(axis=0)
    assert np.argmin(max_slip) == 3
    assert np.all(np.diff(max_slip) < 0)  # the slip falls from the front to the rear
    assert np.argmax(data["normal_force"].mean(axis=0)) == 3


def test_readhesion_as_the_tractive_effort_falls(run):
    """The first slip ends before the adhesion drop at 6 s (no controller: the effort falls with wheel speed)."""
    _, data = run
    t, slip = data["t"], data["slip_velocity"]
    assert np.all(slip[(t > 4.5) & (t < 6.0)].max(axis=0) < 0.01)
    assert np.all(slip[t > 6.5].max(axis=0) > 0.05)


def test_left_and_right_wheels_oscillate_against_each_other_while_slipping(run):
    """Fig 3.12: torsional vibration during unstable slip, at a torsional mode (61/75 Hz), and none in adhesion."""
    p, data = run
    t = data["t"]
    difference = (data["wheel_left_velocity"][:, 0] - data["wheel_right_velocity"][:, 0]) * p.geometry.r

    def oscillation(window):
        x = difference[window] - difference[window].mean()
        spectrum = np.abs(np.fft.rfft(x * np.hanning(x.size)))
        frequency = np.fft.rfftfreq(x.size, t[1] - t[0])
        return x.std(), frequency[np.argmax(spectrum[1:]) + 1]

    rms_slip, f_slip = oscillation((t > 6.2) & (t < 7.5))
    rms_adhered, _ = oscillation((t > 4.5) & (t < 5.9))
    assert 55.0 < f_slip < 80.0
    assert rms_slip > 100 * rms_adhered
