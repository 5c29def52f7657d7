# Seed Section 5.6: closed loop. As 4.8 (noise, 2 % model errors, positive signs) but notch 8;
# wet 0-3 s, dry 3-6 s, low 6-14 s, very low 14-20 s. The very-low slip-ratio
# reference is scaled 15 % above the peak, as the seed does deliberately.
name: sec5_6
description: Simplified estimator + slip-ratio reference adaptation + PI/PD slip control (seed Figs 5.5-5.8)
duration_s: 20.0
pcc_rate_hz: 1000.0
substeps: 1
initial_velocity_mps: 1.39               # 5 km/h: where the adhesion/creep strategy takes over (2.5.1)
rail_angle_rad: 0.017453292519943295   # 1 degree, uphill
wagons: {count: 1, mass_each_kg: 15000.0}
notch:
  - {t: 0.0, notch: 8}
adhesion:
  - {t: 0.0, level: wet}
  - {t: 3.0, level: dry}
  - {t: 6.0, level: low}
  - {t: 14.0, level: very_low}
noise:
  radar_speed_mps: 0.1
  acceleration_mps2: 0.01
  pitch_rad: 0.01
  pitch_rate_radps: 0.01
seed: 56
controller:
  kind: seed
  reference_scale: {very_low: 1.15}
estimator: {kind: simplified, model_error: 0.02, model_error_signs: positive}
