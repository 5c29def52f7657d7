# Torque command from the slip controller to the PCC, one per motor-feedback sample.
# Per-axle arrays are ordered [11, 12, 21, 22]:
# front bogie front, front bogie rear, rear bogie front, rear bogie rear.

# detected_adhesion_level
uint8 LEVEL_UNKNOWN=0
uint8 LEVEL_WET=1
uint8 LEVEL_DRY=2
uint8 LEVEL_LOW=3
uint8 LEVEL_VERY_LOW=4

# mode
uint8 MODE_TRACTIVE_EFFORT=0
uint8 MODE_SLIP_CONTROL=1
uint8 MODE_FALLBACK=2

# fault_flags bit flags (OR-ed).
uint16 FAULT_NONE=0
uint16 FAULT_ESTIMATE_INVALID=1
uint16 FAULT_ESTIMATE_STALE=2
uint16 FAULT_INPUT_NAN=4
uint16 FAULT_INPUT_OUT_OF_RANGE=8

# Stamp: echoes the stamp of the motor-feedback sample this command was computed from,
# so the receiver can match it and reject stale commands. frame_id: base_link.
std_msgs/Header header

float64[4] torque_setpoint    # motor torque setpoint per axle, N m (motor side)
float64 reaction_torque       # reaction torque, N m
float64 slip_ratio_reference  # slip ratio reference, 1

uint8 detected_adhesion_level
uint8 mode
uint16 fault_flags
