# Operator's traction notch (master controller position), sent by the cab/PCC.
# Topic: notch. Published on change and at least at the PCC rate's heartbeat.

uint8 NOTCH_MIN=0
uint8 NOTCH_MAX=8

# Stamp: time the notch was sampled. frame_id: base_link.
std_msgs/Header header

# 0 = idle, 8 = full traction.
uint8 notch
