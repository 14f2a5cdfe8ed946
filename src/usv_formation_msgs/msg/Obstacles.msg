# The static obstacles of the scenario and their avoidance bounds, spec (A3).

# header.stamp: sim time of publication; header.frame_id: Earth frame.
std_msgs/Header header

float64[] x          # obstacle centres along Earth x [m]
float64[] y          # obstacle centres along Earth y [m]
float64 ro_lo        # safety radius Ro_lo (no vessel may come closer) [m]
float64 ro_hi        # influence radius Ro_hi (the potential is zero beyond) [m]
