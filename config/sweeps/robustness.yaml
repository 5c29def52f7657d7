# Robustness of the slip controllers (the seed's future work: noise, parameter
# errors, wheel-radius errors; and the robust controller). Every controller meets the
# same 64 random draws of operating conditions (paired cases): 11 x 64 = 704 closed loops of
# 8 s at 1 kHz (adding grid entries leaves the draws; smc, its integral variant and mpc came last).
#
#   loco sweep config/sweeps/robustness.yaml --out out/sweeps/robustness
#
# Draws: adhesion sequences of 1-3 switches among the four levels and continuous conditions
# -0.5..4 (very_low 0 .. dry 3, and beyond: leaves below very low, sand above dry; each switch
# to another name or to a condition, equally likely; a start at low or better; drops and rises
# at least 1.5 s apart), one of four notch profiles
# (full notch; an increase 4 -> 8 at 3 s, often into low adhesion; a reduction 8 -> 5;
# 6 -> 8 -> 6), 1-6 wagons of 15-40 t, a
# downhill or uphill grade of -1 to +1 degree, 5-72 km/h (1.39-20 m/s) initial speed, sensor
# noise 0.5-2 x the seed's, the seed's 2 % estimator model errors or none, +-1 % wear on
# each wheelset's rolling radius (the estimator and controller assume the nominal radius),
# the simplified or full estimator, and the noise seed. (The continuous conditions were added, and the sweep
# widened the grade from 0..+1 degree and the speed from 1.39-8 m/s: every case differs from
# the sweeps before, see docs/sweeps.md, "The robustness sweep".)
name: robustness
description: >-
  Eleven controllers (five kinds, the seed's, robust, robust without its rate limit, robust with Algorithm 1's four levels, smc, smc with its integral variant, mpc) x 64 paired random draws of adhesion (levels and continuous conditions within and beyond them), notch, train, grade, speed,
  sensor noise, model errors, per-axle wheel-radius errors, estimator and seed.
base: ../scenarios/sec5_6.yaml
set:
  duration_s: 8.0
  estimator: {kind: simplified, model_error: 0.02}   # random model-error signs (the default), per case seed:
                   # lengths err against each other, unlike the seed scenarios' positive signs
  substeps: 2      # 0.5 ms plant steps, the PCC still at 1 kHz: one step a period can fall into a period-2
                   # orbit of the creep force after a rise to dry at low speed (docs/controller.md)
draws: 64
seed: 13
worst: 3
factors:
  controller:
    - none
    - rule_based
    - pi_constant
    - pi_single_curve
    - {kind: seed, reference_scale: {very_low: 1.15}}   # as the seed tuned it (Section 5.6)
    - robust                                             # the robust controller (docs/controller.md)
    - {kind: robust, robust: {ceiling_rise_time_s: null}}   # ablation: robust without the ceiling's rate limit
    - {kind: robust, robust: {reference: levels}}            # ablation: robust on Algorithm 1 (the continuous reference against it)
    - smc                                                # sliding mode (2.16)-(2.17) on robust's reference (docs/controller.md)
    - {kind: smc, smc: {integral: true}}                 # its integral sliding variant
    - mpc                                                # model-predictive, on robust's reference
  adhesion:   # the four named levels and a continuous condition in -0.5..4 (CONDITION_RANGE), each switch one of the five
    random_sequence:
      values: [dry, wet, low, very_low]
      conditions: [-0.5, 4.0]
      first: [dry, wet, low, {uniform: [1.0, 4.0]}]    # starts at low or better, as before
      switches: [1, 3]
      min_dwell_s: 1.5
  notch:
    choice:
      - 8
      - [{t: 0.0, notch: 4}, {t: 3.0, notch: 8}]
      - [{t: 0.0, notch: 8}, {t: 4.0, notch: 5}]
      - [{t: 0.0, notch: 6}, {t: 2.0, notch: 8}, {t: 5.5, notch: 6}]
  wagon_count: {integers: [1, 6]}
  wagon_mass_each_kg: {uniform: [15000.0, 40000.0]}
  rail_angle_rad: {uniform: [-0.01745, 0.01745]}     # -1 to +1 degree (uphill positive)
  initial_velocity_mps: {uniform: [1.39, 20.0]}
  noise_scale: {uniform: [0.5, 2.0]}
  model_error: {choice: [0.0, 0.02]}
  wheel_radius_error: {uniform: [-0.01, 0.01]}
  estimator: {choice: [simplified, full]}
  seed: {integers: [0, 999999]}
