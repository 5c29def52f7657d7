# Transnet 8E (Bo-Bo) model parameters: the seed's Appendix B, Tables B.1-B.12.
# SI units throughout (kg, m, s, N, rad). Symbols follow the seed; each value is
# loaded into a typed, immutable object by loco_core.params.load_parameters().
# Values marked "assumed" are not given in the seed; the reason is beside them.

polach:                      # Table B.1: constant adhesion parameters
  a: 0.00821                 # m, half-axis of the contact ellipse
  b: 0.00796                 # m, half-axis of the contact ellipse
  G: 82.677e9                # Pa, shear modulus
  C1: 4.2836                 # -, Kalker's linear theory coefficient
  mu_inf_over_mu_0: 0.4      # -, ratio of friction coefficients

adhesion_levels:             # Table B.2, lowest to highest (Algorithm 1 order)
  very_low: {k_A: 0.3, k_S: 0.1, mu_0: 0.03, B: 0.1}   # B in s/m
  low:      {k_A: 0.6, k_S: 0.2, mu_0: 0.06, B: 0.2}
  wet:      {k_A: 1.0, k_S: 1.0, mu_0: 0.30, B: 0.6}
  dry:      {k_A: 1.0, k_S: 1.0, mu_0: 0.55, B: 0.6}

masses:                      # Table B.3, kg
  m_V: 62120                 # vehicle body
  m_B1: 11000                # front bogie
  m_B2: 11000                # rear bogie
  m_W: 3400                  # wheelset (each); = m_MH + m_WW below
  m_MH: 1700                 # assumed: motor and housing (seed gives no value;
  m_WW: 1700                 #   equal split keeps the static axle loads summing to m g)

inertias:                    # Table B.4, kg m^2
  I_V: 3793457
  I_B1: 33585
  I_B2: 33585
  I_L: 154
  I_R: 154.1
  I_G: 24.982
  I_P: 0.161
  I_M: 16.205

stiffness:                   # Table B.5
  k_1: 30.152e6              # N m/rad, left wheel to gear wheel
  k_2: 21.120e6              # N m/rad, right wheel to gear wheel
  k_3: 7.382e6               # N m/rad, pinion to motor
  k_P: 782e3                 # N/m, primary suspension vertical (each wheelset)
  k_PX: 101.5e6              # N/m, primary suspension longitudinal (each wheelset)
  k_S: 20e6                  # N/m, secondary suspension (each of four)
  k_T: 25e6                  # N/m, traction rods (each bogie)

damping:                     # Table B.6
  c_1: 100.507               # N m s/rad
  c_2: 70.401                # N m s/rad
  c_3: 24.608                # N m s/rad
  c_P: 50e3                  # N s/m
  c_S: 50e6                  # N s/m
  c_T: 1e6                   # N s/m

geometry:                    # Table B.7, m
  r: 0.61                    # wheel radius (r_L = r_R = r)
  H_VT: 1.0
  H_C: 0.8
  H_BT: 0.2
  H_P: 0.3
  L_B1: 4.425
  L_B2: 3.425
  L_C: 7.56
  L_P: 1.64
  L_S: 0.3
  L_MB: 0.24
  L_V11: 4.725
  L_V12: 4.125
  L_V21: 3.125
  L_V22: 3.725
  L_MP: 0.5
  L_MW: 0.9

traction:                    # Table B.8
  R: 6.764705882352941       # -, gear ratio 115/17
  P_max: 800e3               # W
  F_max: 287.6e3             # N
  k_f: 1000                  # N s/m, torque reduction factor
  n_axles: 4                 # -
  tau_M: 0.05                # s, inverter and motor time constant

wagons:                      # Table B.9
  n_wagons: 1                # -
  m_W: 15000                 # kg, all wagons
  I_W: 1600                  # kg m^2, all wagon wheelsets
  k_C: 100e6                 # N/m, coupler stiffness
  c_C: 300e6                 # N s/m, coupler damping
  r_W: 0.46                  # assumed: m, wagon wheel radius (not in the seed; 920 mm freight wheel)
  axles_per_wagon: 4         # assumed: for Q_W (3.48a) and Davis m_a, n (3.50)

rolling_resistance:          # Table B.10, Modified Davis (3.50)
  K_a: 0.85
  k_ad: 0.07

estimation_geometry:         # Table B.11, m
  H_CT: 0.2
  H_BR: 0.7954
  H_TR: 1.11
  L_VT1: 4.425
  L_VT2: 3.425
  L_BN: 1.64

controller:                  # Table B.12
  tau_LPF: 0.8               # s, rail angle filter (4.20)
  K_P: 1000                  # PD proportional gain (speed differential, Fig 5.1)
  K_D: 20                    # PD derivative gain
  tau_D: 0.001               # s, PD derivative filter
  K_p: 2261.9                # PI proportional gain
  K_i: 5055.3                # PI integral gain
  K_a: 442.1e-6              # PI anti-windup gain
  K_pfast: 4090.6            # fast PI proportional gain
  K_ifast: 32.12e3           # fast PI integral gain
  K_afast: 244.5e-6          # fast PI anti-windup gain

environment:
  g: 9.81                    # m/s^2

# What each axle-hung motor's housing reacts on the bogie, (3.40) and through it (3.44):
#   seed:   T_M, as the seed writes (3.40)/(3.44) (and its full estimator's (4.52)); reproduces the seed.
#   geared: R T_M, the geared torque the housing carries (pinion reaction + stator torque).
# Evidence for the default: docs/controller.md, "Motor-housing reaction".
motor_housing_reaction: seed
