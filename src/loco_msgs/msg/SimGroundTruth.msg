# Simulator ground truth for analysis, one per simulation step (PCC rate).
# Never consumed by the estimator or controller.
# Per-axle arrays are ordered [11, 12, 21, 22]:
# front bogie front, front bogie rear, rear bogie front, rear bogie rear.

# adhesion_level (same values as TorqueCommand.LEVEL_*)
uint8 LEVEL_UNKNOWN=0
uint8 LEVEL_WET=1
uint8 LEVEL_DRY=2
uint8 LEVEL_LOW=3
uint8 LEVEL_VERY_LOW=4

# sim_flags bit flags (OR-ed).
uint16 SIM_OK=0
uint16 SIM_FALLBACK_TORQUE=1

# Stamp: simulation time of the state. frame_id: base_link.
std_msgs/Header header

float64 position        # distance travelled along the track, m
float64 velocity        # locomotive velocity, m/s
float64 acceleration    # locomotive acceleration, m/s^2
float64 rail_angle      # track gradient angle, rad, uphill positive
float64 body_pitch      # car body pitch angle relative to the rail, rad (nose up positive)
float64 coupler_force   # coupler force, N (positive = locomotive pulling)
float64 wagon_velocity  # velocity of the trailing load, m/s

float64[4] adhesion_force          # N
float64[4] normal_force            # N
float64[4] adhesion_coefficient    # 1
float64[4] slip_ratio              # 1
float64[4] slip_velocity           # wheel surface velocity - velocity, m/s
float64[4] wheel_surface_velocity  # m/s
float64[4] wheel_left_velocity     # rad/s
float64[4] wheel_right_velocity    # rad/s
float64[4] motor_velocity          # motor shaft, rad/s
float64[4] motor_torque            # applied motor torque, N m
float64[4] torque_command          # commanded motor torque received, N m

uint8 adhesion_level
uint16 sim_flags
