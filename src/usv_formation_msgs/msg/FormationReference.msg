# The mission plan at control step k, spec (G1): virtual leader p_0(t_k) and its rate, and every
# vessel's slot p_0 + p_id (the original offsets, without lead compensation). Published by the
# plant for recording and display; every guidance node evaluates the same plan from its parameters.

# header.stamp: t_k (sim time); header.frame_id: Earth frame.
std_msgs/Header header

uint64 k             # control-step index

float64 x            # p_0 along Earth x [m]
float64 y            # p_0 along Earth y [m]
float64 x_dot        # p_0 rate along Earth x [m/s]
float64 y_dot        # p_0 rate along Earth y [m/s]

float64[] slot_x     # p_0 + p_id for vessel i = index + 1, Earth x [m]
float64[] slot_y     # p_0 + p_id, Earth y [m]
