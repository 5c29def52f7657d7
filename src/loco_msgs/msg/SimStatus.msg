# Simulator timing status.

# timing_mode
uint8 LOCKSTEP=0
uint8 REALTIME=1
uint8 REPLAY=2

# Stamp: simulation time. frame_id: empty.
std_msgs/Header header

uint64 period            # number of PCC periods (simulation steps) since start
uint32 deadline_misses   # steps whose torque command arrived late
float64 last_latency_s   # latency of the last torque command, s
uint8 timing_mode
bool fallback_active     # true while the sim applies fallback torque
