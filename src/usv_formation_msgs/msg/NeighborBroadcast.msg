# Spec (G2): what vessel j sends to the vessels that listen to it (a_ij = 1), once per control
# step k, computed from its own state at t_k only (so it can be sent before j waits for anyone).
# SI units; Earth frame (x, y horizontal, z up).

# header.stamp: t_k (sim time); header.frame_id: Earth frame.
std_msgs/Header header

# Sender, 1-based (1..N).
uint32 vessel_id

# Control-step index of the state this was computed from.
uint64 k

# true: hand point h_j = p_j + l_j [cos psi_j, sin psi_j] (guidance.neighbor_hand);
# false: the CG position p_j (the paper's broadcast).
bool hand_point

float64 x        # h_j (or p_j) along Earth x [m]
float64 y        # h_j (or p_j) along Earth y [m]
float64 x_dot    # its velocity along Earth x [m/s] (ground velocity incl. current)
float64 y_dot    # its velocity along Earth y [m/s]
