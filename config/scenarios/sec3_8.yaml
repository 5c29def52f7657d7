# Seed Section 3.8: open loop (tractive-effort curve only), unstable slip and re-adhesion.
# Appendix B parameters, one 15 t wagon, 1 degree grade, notch 2, low adhesion for
# 0-6 s and very low after. The seed does not state the initial speed; "initially the
# motors output the most torque" means below the notch-2 crossover velocity (0.70 m/s),
# so the run starts from rest (the standstill regularisation of loco_core.polach applies).
name: sec3_8
description: Open-loop unstable slip and re-adhesion (seed Figs 3.8-3.12)
duration_s: 12.0
pcc_rate_hz: 1000.0
substeps: 1
initial_velocity_mps: 0.0
rail_angle_rad: 0.017453292519943295   # 1 degree, uphill
wagons: {count: 1, mass_each_kg: 15000.0}
notch:
  - {t: 0.0, notch: 2}
adhesion:
  - {t: 0.0, level: low}
  - {t: 6.0, level: very_low}
noise: {}
seed: 1
controller: none
estimator: none
