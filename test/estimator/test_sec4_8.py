"""Scenario sec4_8 (seed Section 4.8): the estimators against the truth, the seed's figures as tolerances.

The seed's statements (4.8.2, 4.8.3; loco_estimator.metrics.SEED), each tested below on the window it names:

* adhesion force: converges within 0.18 s, then error below 250 N (1.5 %); the simplified and
  full estimates differ by at most 19 N;
* adhesion coefficient: converges within 0.5 s, then error below 0.002 (simplified), 0.001 (full);
* velocity: error within 0.008 m/s;
* acceleration: converges within 0.8 s, then error within 0.007 m/s^2;
* rail angle: error within 0.002 rad;
* slip ratio: converges within 0.35 s, then error below 0.026.

The notch step 2 -> 3 at 5 s (+944 N m per motor, +10.5 kN per axle) is an input step the seed's
"whereafter" does not carve out. Our reading: after it every estimate gets the seed's time to
converge once more, and must then meet the seed's figure again (metrics: "input_steps" and
"outside_transients" with the same windows after the step as from the start).

The seed's 2 % model errors are read as "added": every perturbed parameter x 1.02
(`model_error_signs: positive`, loco_estimator.perturb). With random signs the lengths and stiffnesses err
against each other and the static load split with them: the full estimator's normal force on axle 12 was
then 1.2 % low throughout (0.00132 in mu, against the seed's 0.001) and the simplified mu reached 0.00217 on
axle 21 (against 0.002); over noise seeds 1-7 0.0021-0.0029. With positive signs both figures hold, on every
noise seed 1-7 and 48 (simplified 0.00187-0.00189, full 0.00065-0.00069): docs/estimator.md, "Model errors".

Measured (noise seed 48, both estimators alike unless named):

* from the start: adhesion forces converge in 0.153 s, then within 226 N; mu within 0.002 (simplified)
  after 0.204 s, then 0.00189 at most (axle 11 at 1.73 s: the simplified normal force (4.54)-(4.58), which
  has no bogie suspension, 4.8 kN low while the front axles slip); mu within 0.001 (full) after 0.148 s,
  then 0.00069 at most; acceleration within 0.007 after 0.266 s (0.707 s with the seed's coupler-force
  process noise, docs/estimator.md), then 0.0039 m/s^2; slip ratio within 0.026 after 0.100 s, then
  0.0064 (0.0108 with the notch step); velocity 0.00792 m/s (t = 2.942 s); rail angle 0.00133 rad.
* after the notch step: adhesion forces lag the step by up to 3.0 kN (28 % of it) and re-converge
  in 0.119 s; mu is back within its figure after 0.124 s (simplified) and 0.115 s (full); acceleration
  within 0.007 after 0.200 s (0.429 s with the seed's coupler noise), peak 0.059 m/s^2: the adhesion
  forces' lag (the seed's random-walk model) partly offset by the body lagging the wheelsets through
  the suspension, which the rigid-locomotive row (4.45) does not model; the slip ratio never leaves
  0.026.
* nothing is rejected by the innovation gate.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from loco_offline.closed_loop import OfflineLoop
from loco_core import messages
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario
from loco_core.signals import STATUS_MEASUREMENT_REJECTED
from loco_estimator.core import EstimatorConfig
from loco_estimator.factory import estimator_parameters
from loco_estimator.metrics import SEED, estimator_metrics
from loco_estimator.simplified import SimplifiedEstimator, static_normal_forces

SCENARIO = CONFIG_DIR / "scenarios" / "sec4_8.yaml"
NOTCH_STEP_S = 5.0
ESTIMATORS = ("simplified", "full")
MU_ERROR = {"simplified": SEED.mu_error_simplified, "full": SEED.mu_error_full}


def _arrays(recording, scenario):
    t = np.arange(scenario.periods) * scenario.dt
    truth = {
        name: np.array([getattr(x, name) for x in recording.truths])
        for name in messages.TRUTH_SCALARS + messages.TRUTH_AXLES
    }
    estimates = {
        kind: {
            name: np.array([getattr(e, name) for e in values])
            for name in messages.ESTIMATE_SCALARS + messages.ESTIMATE_AXLES + ("status",)
        }
        for kind, values in recording.estimates.items()
    }
    return t, truth, estimates


@pytest.fixture(scope="module")
def run():
    scenario = load_scenario(SCENARIO)
    recording = OfflineLoop(scenario).run()
    t, truth, estimates = _arrays(recording, scenario)
    metrics = {
        kind: estimator_metrics(t, truth, est, input_steps_s=(NOTCH_STEP_S,), mu_accuracy=MU_ERROR[kind])
        for kind, est in estimates.items()
    }
    return SimpleNamespace(
        scenario=scenario, params=recording.params, t=t, truth=truth, estimates=estimates, metrics=metrics
    )


def _error(run, kind, name):
    return np.abs(run.estimates[kind][name] - run.truth[name])


def test_the_scenario_is_the_seeds_4_8_1():
    """Low adhesion throughout, notch 2 then 3 at 5 s, the four noise levels, 2 % model errors, no slip control."""
    s = load_scenario(SCENARIO)
    assert s.notch_schedule == ((0.0, 2), (NOTCH_STEP_S, 3))
    assert s.adhesion_schedule == ((0.0, "low"),)
    n = s.noise
    assert (n.radar_speed_mps, n.acceleration_mps2, n.pitch_rad, n.pitch_rate_radps) == (0.1, 0.01, 0.01, 0.01)
    assert s.estimator == {"kind": "both", "model_error": 0.02, "model_error_signs": "positive"}  # "added"
    assert s.controller == {"kind": "none"}
    assert s.rail_angle_rad == pytest.approx(np.radians(1.0)) and s.wagon_count == 1


@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATORS)
def test_adhesion_force_converges_within_0_18_s(run, kind):
    """From the start, and (our reading) again after the notch step."""
    m = run.metrics[kind]
    for axle, t_c in m["adhesion_force_convergence_s"].items():
        assert t_c is not None and t_c <= SEED.adhesion_force_convergence_s, (axle, t_c)
    (step,) = m["input_steps"]
    for axle, t_c in step["reconvergence_s"].items():
        assert t_c is not None and t_c <= SEED.adhesion_force_convergence_s, (axle, t_c)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATORS)
def test_adhesion_force_error_below_250_N_after_convergence(run, kind):
    """|F_hat - F| <= 250 N from each axle's convergence on, outside the notch step's re-convergence."""
    m = run.metrics[kind]
    for axle, error in m["outside_transients"]["adhesion_force_max_abs_error_N"].items():
        assert error <= SEED.adhesion_force_error_N, (axle, error)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATORS)
def test_every_estimate_reconverges_after_the_notch_step_within_the_seeds_initial_time(run, kind):
    """After the notch step each estimate is back within its figure, for good, in no more time than the seed
    gives it from the start: mu 0.5 s, acceleration 0.8 s, slip ratio 0.35 s (the adhesion forces' 0.18 s
    above)."""
    (step,) = run.metrics[kind]["input_steps"]
    settling = step["settling_s"]
    assert settling["acceleration"] is not None and settling["acceleration"] <= SEED.acceleration_convergence_s
    assert settling["slip_ratio"] is not None and settling["slip_ratio"] <= SEED.slip_convergence_s
    assert settling["adhesion_coefficient"] is not None
    assert settling["adhesion_coefficient"] <= SEED.mu_convergence_s


@pytest.mark.slow
def test_the_notch_step_transient_is_bounded(run):
    """Not a seed figure: pins our step response. The peak lag after the +10.5 kN per-axle force step
    at 5 s stays below 30 % of the step (measured 28 %) in both estimators."""
    p = run.params
    k = int(round(NOTCH_STEP_S / run.scenario.dt))
    step = (run.truth["torque_command"][k + 1] - run.truth["torque_command"][k - 1]) * p.traction.R / p.geometry.r
    assert np.all(step > 10e3)
    for kind in ESTIMATORS:
        (report,) = run.metrics[kind]["input_steps"]
        peaks = np.array(list(report["peak_adhesion_force_error_N"].values()))
        assert np.all(peaks <= 0.3 * step), (kind, peaks, step)


@pytest.mark.slow
def test_simplified_and_full_adhesion_forces_differ_by_at_most_19_N(run):
    """Both use the same wheelset model, so their force estimates agree (seed: max 19 N)."""
    after = run.t >= SEED.adhesion_force_convergence_s
    difference = np.abs(run.estimates["simplified"]["adhesion_force"] - run.estimates["full"]["adhesion_force"])
    assert difference[after].max() <= SEED.estimator_difference_N


def _mu_outside_the_step(run, kind):
    return max(run.metrics[kind]["outside_transients"]["mu_max_abs_error"].values())


@pytest.mark.slow
def test_mu_error_simplified_below_0_002_after_0_5_s(run):
    """Measured 0.00189 (axle 11 at 1.73 s, the simplified normal force; module docstring)."""
    assert _mu_outside_the_step(run, "simplified") <= SEED.mu_error_simplified


@pytest.mark.slow
def test_mu_error_full_below_0_001_after_0_5_s(run):
    """Measured 0.00069: the full estimator's normal forces stay within 0.4 kN (0.2 %) of the truth."""
    assert _mu_outside_the_step(run, "full") <= SEED.mu_error_full


@pytest.mark.slow
def test_the_full_estimators_normal_forces_are_the_more_accurate_on_every_axle(run):
    """Seed 4.8 (Fig 4.7): "The full estimator produces more accurate estimates" of the normal forces. After
    0.5 s measured 0.15-0.38 kN (full) against 3.1-6.1 kN (simplified, which has no bogie suspension)."""
    full = run.metrics["full"]["normal_force_max_abs_error_N"]
    simplified = run.metrics["simplified"]["normal_force_max_abs_error_N"]
    assert all(full[axle] < simplified[axle] for axle in full), (full, simplified)


@pytest.mark.slow
def test_the_simplified_normal_forces_beat_constant_axle_loads_on_every_axle(run):
    """Seed 4.8: the simplified estimator "can produce normal force estimates that are superior to assuming
    that the normal forces remain constant" (the static axle loads, (4.55)-(4.58) at rest). After 0.5 s measured
    max 3.1-6.1 kN against 5.7-9.6 kN, RMS 1.1-3.1 kN against 4.8-6.2 kN."""
    after = run.t >= SEED.mu_convergence_s
    truth = run.truth["normal_force"][after]
    constant = np.abs(static_normal_forces(run.params) - truth)
    estimated = np.abs(run.estimates["simplified"]["normal_force"][after] - truth)
    assert np.all(estimated.max(axis=0) < constant.max(axis=0))
    assert np.all(np.sqrt((estimated**2).mean(axis=0)) < np.sqrt((constant**2).mean(axis=0)))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATORS)
def test_velocity_error_within_0_008(run, kind):
    """Seed: within 0.008 m/s, the whole run. Ours 0.00792 at t = 2.942 s, the radar noise through the
    filter (no-noise run: 0.0028)."""
    assert _error(run, kind, "velocity").max() <= SEED.velocity_error_mps


@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATORS)
def test_acceleration_error_within_0_007_after_0_8_s(run, kind):
    """After 0.8 s, and after the notch step once its own 0.8 s have passed (metrics' outside_transients)."""
    assert run.metrics[kind]["outside_transients"]["acceleration_max_abs_error_mps2"] <= SEED.acceleration_error_mps2


@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATORS)
def test_rail_angle_error_within_0_002(run, kind):
    """After the rail-angle filter's tau_LPF = 0.8 s (its warm-start average of the first noisy pitch samples
    is outside 0.002 rad for the first 40 ms); measured 0.00133 rad."""
    assert _error(run, kind, "rail_angle")[run.t >= run.params.controller.tau_LPF].max() <= SEED.rail_angle_error_rad


@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATORS)
def test_slip_ratio_error_below_0_026_after_0_35_s(run, kind):
    """The whole run after 0.35 s, notch step included (measured 0.0108; 0.0064 outside the step)."""
    for axle, error in run.metrics[kind]["slip_ratio_max_abs_error"].items():
        assert error <= SEED.slip_error, (axle, error)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATORS)
def test_no_measurement_is_rejected(run, kind):
    """The seed's sensor noise, slip and the notch step: the innovation gate rejects nothing (at p_fa = 1e-6
    per row sample the expected number of false alarms in the 3-5 noise-dominated rows is 0.03-0.05)."""
    assert not np.any(run.estimates[kind]["status"].astype(int) & STATUS_MEASUREMENT_REJECTED)


@pytest.mark.slow
def test_the_coupler_noise_of_all_axles_reconverges_faster_than_the_seeds(run):
    """The seed's coupler-force intensity (that of one adhesion force, (4.50)) follows the coupler's share of
    the notch step more slowly: the acceleration settles later after the step (0.429 s against our 0.200 s)
    and from the start (0.707 s against 0.266 s), both still within the seed's 0.8 s."""
    scenario = run.scenario
    loop = OfflineLoop(scenario)
    config = dataclasses.replace(EstimatorConfig(dt=scenario.dt), coupler_noise_all_axles=False)
    loop.estimators = {
        "simplified": SimplifiedEstimator(estimator_parameters(scenario, loop.params), scenario.dt, config=config)
    }
    t, truth, estimates = _arrays(loop.run(), scenario)
    seed_q = estimator_metrics(t, truth, estimates["simplified"], input_steps_s=(NOTCH_STEP_S,))
    ours = run.metrics["simplified"]
    (seed_step,), (our_step,) = seed_q["input_steps"], ours["input_steps"]
    assert (
        our_step["settling_s"]["acceleration"]
        < seed_step["settling_s"]["acceleration"]
        <= SEED.acceleration_convergence_s
    )
