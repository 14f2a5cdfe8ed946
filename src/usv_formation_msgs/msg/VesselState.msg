# Full state of one vessel at one control step (Li et al. 2025, 3-DOF USV model).
# All quantities in SI units. Earth frame: x, y in the horizontal plane, heading psi
# measured counter-clockwise from +x (z up). Body frame: u along the bow, v along the body y axis
# (90 deg CCW from the bow, i.e. to port), r about +z.

# header.stamp: time of this state (sim time when use_sim_time is true);
# header.frame_id: the Earth frame the pose is expressed in.
std_msgs/Header header

# Vessel identifier, 1-based (1..N).
uint32 vessel_id

# Control-step index (0 at the start of a run).
uint64 k

# Pose in the Earth frame.
float64 x        # position along Earth x [m]
float64 y        # position along Earth y [m]
float64 psi      # heading [rad], CCW from +x

# Body-frame velocities (relative to the water).
float64 u        # surge velocity [m/s]
float64 v        # sway velocity [m/s]
float64 r        # yaw rate [rad/s]

# Ground velocity in the Earth frame, including the current:
# [x_dot, y_dot] = R(psi) [u, v] + V_c.
float64 x_dot    # d x / dt [m/s]
float64 y_dot    # d y / dt [m/s]
