# Output of the adhesion estimator, one per PCC sample.
# Per-axle arrays are ordered [11, 12, 21, 22]:
# front bogie front, front bogie rear, rear bogie front, rear bogie rear.

# Which estimator produced this sample.
uint8 SIMPLIFIED=0
uint8 FULL=1

# status bit flags (OR-ed).
uint16 OK=0
uint16 RADAR_STALE=1
uint16 RADAR_INVALID=2
uint16 IMU_INVALID=4
uint16 MOTOR_INVALID=8
uint16 NOT_CONVERGED=16
# A measurement (radar, accelerometer, IMU angle or rate, an encoder) failed the estimator's innovation
# gate and was skipped this sample; rejected without a break for the estimator's persistence time
# (loco_estimator EstimatorConfig.gate_persistence_s), it also sets its sensor's INVALID bit.
uint16 MEASUREMENT_REJECTED=32

# Stamp: time of the motor-feedback sample the estimate was computed from. frame_id: base_link.
std_msgs/Header header

float64 velocity          # locomotive velocity over ground, m/s (x forward)
float64 acceleration      # locomotive acceleration, m/s^2
float64 rail_angle        # track gradient angle, rad, uphill positive
float64 coupler_force     # coupler force towards the train, N (positive = locomotive pulling)

float64[4] adhesion_force          # tangential wheel-rail force per axle, N
float64[4] normal_force            # wheel-rail normal force per axle, N
float64[4] adhesion_coefficient    # adhesion_force / normal_force, 1
float64[4] slip_ratio              # (wheel surface velocity - velocity) / velocity, 1
float64[4] wheel_surface_velocity  # wheel radius * wheel angular velocity, m/s

uint8 estimator
uint16 status
