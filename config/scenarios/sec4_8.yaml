# Seed Section 4.8: estimator validation, open-loop torque from the notches (no slip control).
# As 3.8 but low adhesion throughout; notch 2 for 0-5 s, notch 3 after; sensor noise
# sigma 0.1 m/s (radar), 0.01 m/s^2 (accelerometer), 0.01 rad (pitch), 0.01 rad/s
# (pitch rate); 2 % errors "added" to the estimator parameters except masses and wheel radii
# (model_error_signs: positive, every one x 1.02: docs/estimator.md, "Model errors").
name: sec4_8
description: Simplified and full estimators against the truth (seed Figs 4.5-4.11)
duration_s: 10.0
pcc_rate_hz: 1000.0
substeps: 1
initial_velocity_mps: 0.5
rail_angle_rad: 0.017453292519943295   # 1 degree, uphill
wagons: {count: 1, mass_each_kg: 15000.0}
notch:
  - {t: 0.0, notch: 2}
  - {t: 5.0, notch: 3}
adhesion:
  - {t: 0.0, level: low}
noise:
  radar_speed_mps: 0.1
  acceleration_mps2: 0.01
  pitch_rad: 0.01
  pitch_rate_radps: 0.01
seed: 48
controller: none
estimator: {kind: both, model_error: 0.02, model_error_signs: positive}
