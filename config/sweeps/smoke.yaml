# The smoke sweep the tests run end to end: one short case per controller kind, under the
# same random draw (sensor noise, model error, worn wheels, an adhesion drop), plus a sixth
# with the full estimator. At most 8 short cases (one per kind).
name: smoke
description: Smoke test of loco sweep (8 controller kinds, 1.5 s each, an adhesion drop at 0.8 s)
base: ../scenarios/sec5_6.yaml
set:
  duration_s: 1.5
  initial_velocity_mps: 4.0
  adhesion:
    - {t: 0.0, level: dry}
    - {t: 0.8, level: low}
  controller: {kind: seed}
  estimator: {kind: simplified, model_error: 0.02}   # random model-error signs (the default), as robustness.yaml
seed: 13
worst: 1
factors:
  controller: [none, rule_based, pi_constant, pi_single_curve, seed, robust, smc, mpc]
  noise_scale: {uniform: [0.5, 1.5]}
  wheel_radius_error: {uniform: [-0.01, 0.01]}
  seed: {integers: [0, 999999]}
