"""Scenario sec5_6 closed loop (seed Section 5.6) against the seed's result and the issue's targets.

Run with the scenario's own controller (the seed's, very-low reference x 1.15) and with kinds
'robust' (sec5_6 with the robust controller must still meet the seed's results), 'smc'
and 'mpc' (the same checks)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from loco_offline.closed_loop import OfflineLoop
from loco_core import messages
from loco_core.params import CONFIG_DIR
from loco_core.polach import curves
from loco_core.scenario import load_scenario
from loco_core.signals import LEVEL_CODES
from loco_core.traction import torque_setpoint
from loco_slip_control.metrics import control_metrics
from loco_slip_control.reference import build_reference_tables

pytestmark = pytest.mark.slow  # the whole 20 s scenario


@pytest.fixture(scope="module", params=["scenario", "robust", "smc", "mpc"])
def closed_loop(request):
    scenario = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml")
    if request.param != "scenario":
        scenario = dataclasses.replace(scenario, controller={"kind": request.param})
    recording = OfflineLoop(scenario).run()
    truth = {
        name: np.array([getattr(x, name) for x in recording.truths])
        for name in messages.TRUTH_SCALARS + messages.TRUTH_AXLES + ("adhesion_level",)
    }
    command = {
        "torque_setpoint": np.array([c.torque_setpoint for c in recording.commands]),
        "reaction_torque": np.array([c.reaction_torque for c in recording.commands]),
        "slip_ratio_reference": np.array([c.slip_ratio_reference for c in recording.commands]),
        "detected_level": np.array([c.detected_level for c in recording.commands]),
    }
    t = np.arange(scenario.periods) * scenario.dt
    tables = build_reference_tables(recording.params)
    metrics = control_metrics(t, truth, command, [6.0, 14.0], tables, wheel_radius=recording.params.geometry.r)
    return scenario, recording, t, truth, command, metrics


def test_rear_wheelset_slip_suppressed_within_the_seeds_1_4_s(closed_loop):
    *_, metrics = closed_loop
    low, very_low = metrics["slip_suppression_time_s"]
    assert low is not None and low <= 1.4
    assert very_low is not None and very_low <= 1.4


def test_no_runaway_slip_anywhere(closed_loop):
    """Issue target: no wheel's slip velocity above 3 m/s in the whole run."""
    *_, metrics = closed_loop
    assert max(metrics["max_slip_velocity_mps"].values()) < 3.0


def test_adhesion_utilisation_on_low_and_very_low(closed_loop):
    """Issue target: >= 0.90 averaged over each of the low and very-low phases, transients included."""
    *_, metrics = closed_loop
    assert metrics["adhesion_utilisation"]["low"] >= 0.90
    assert metrics["adhesion_utilisation"]["very_low"] >= 0.90


def test_front_wheelset_slip_in_wet_is_suppressed_by_the_speed_differential_controller(closed_loop):
    """Seed: in wet the front wheelset slips and the PD cuts T_11 below the rear wheelset's torque;
    the slip then ends well before the change to dry at 3 s."""
    scenario, recording, t, truth, command, _ = closed_loop
    wet = t < 3.0
    lam = truth["slip_ratio"]
    peak = curves(recording.params)["wet"]
    v = truth["velocity"]
    ratio = [lam[k, 0] / peak.peak(0.5 * truth["normal_force"][k, 0], v[k])[0] for k in np.flatnonzero(wet)[::20]]
    if scenario.controller["kind"] == "seed":
        assert max(ratio) > 1.0  # the front wheelset does slip in wet
        cut = command["torque_setpoint"][wet, 0] < command["torque_setpoint"][wet, 3] - 100.0
        assert cut.any()  # the PD reduced T_11 relative to T_22
    else:  # robust, smc, mpc: the axle guard keeps it below the line
        assert max(ratio) < 1.25
    late_wet = (t > 2.0) & (t < 3.0)
    assert np.all(truth["slip_velocity"][late_wet, 0] < 0.05)


def test_slip_does_not_recur_after_suppression(closed_loop):
    """Seed: after the reaction the slip controller prevents unstable slip from recurring: the rear
    wheelset's slip ratio stays within the 10 % band of its reference to the end of each phase."""
    scenario, recording, t, truth, command, metrics = closed_loop
    for t_drop, suppression, t_end in (
        (6.0, metrics["slip_suppression_time_s"][0], 14.0),
        (14.0, metrics["slip_suppression_time_s"][1], 20.0),
    ):
        after = (t > t_drop + suppression) & (t < t_end)
        assert np.all(truth["slip_ratio"][after, 3] <= 1.1 * command["slip_ratio_reference"][after])


def test_the_true_level_is_detected_whenever_the_rear_wheelset_slips_unstably(closed_loop):
    """Seed 5.6.2: "the correct slip ratio reference is detected when unstable slip occurs during low adhesion"
    (Algorithm 1's level; in the stable region the levels lie too close to tell apart, which the seed says too).
    In the low and very-low phases, wherever the rear wheelset's true slip ratio is beyond its level's peak,
    the detected level is the true one (measured with the seed's controller: from 7 ms after the drop to low,
    23 ms to very low, to the end of each phase)."""
    scenario, recording, t, truth, command, _ = closed_loop
    for level, (start, end) in (("low", (6.0, 14.0)), ("very_low", (14.0, 20.0))):
        peak = curves(recording.params)[level]
        phase = np.flatnonzero((t >= start) & (t < end))
        unstable = [
            k
            for k in phase
            if truth["slip_ratio"][k, 3] > peak.peak(0.5 * truth["normal_force"][k, 3], truth["velocity"][k])[0]
        ]
        if scenario.controller["kind"] == "seed":
            assert unstable, level  # the drop makes the rear wheelset slip (smc and mpc keep it stable in very low)
        assert np.all(command["detected_level"][unstable] == LEVEL_CODES[level]), level


def test_commands_are_finite_and_within_the_setpoint(closed_loop):
    """0 <= T_ij <= T*_ij every period, T* from the notch and each motor's measured speed (2.3), (3.38);
    and the controller does cut: some command is well below its T* (the slip control acted)."""
    _, recording, *_ = closed_loop
    p = recording.params
    torques = np.array([c.torque_setpoint for c in recording.commands])
    ceiling = np.array([torque_setpoint(8, m.motor_velocity, p.traction, p.geometry) for m in recording.measurements])
    assert np.all(np.isfinite(torques)) and np.all(torques >= 0.0)
    assert np.all(torques <= ceiling + 1e-6)
    assert np.any(torques[:, 3] < 0.8 * ceiling[:, 3])
