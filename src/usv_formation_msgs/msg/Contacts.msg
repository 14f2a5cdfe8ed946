# What vessel `vessel_id` senses at control step k (radar/AIS, spec R27): the other vessels and
# the obstacles within the sensor range (scenario key sensing.range; unlimited by default).
# Published by the plant; the guidance node takes its repulsion inputs (A2), (A4) from it.
# Order: vessels by ascending id, obstacles in scenario order. Obstacles are given at t_k (spec §17:
# a moving contact at p(0) + v t_k) with their velocity (0 for a fixed obstacle; the velocity arrays
# are either empty, meaning every obstacle fixed, or as long as obstacle_x).

# header.stamp: t_k (sim time); header.frame_id: Earth frame.
std_msgs/Header header

uint32 vessel_id     # the sensing vessel, 1-based
uint64 k             # control-step index

uint32[] ids         # other vessels in range, 1-based
float64[] x          # their positions along Earth x [m]
float64[] y          # their positions along Earth y [m]
float64[] obstacle_x # obstacles in range, Earth x [m]
float64[] obstacle_y # obstacles in range, Earth y [m]
float64[] obstacle_vx # §17: their velocities along Earth x [m/s] (0: fixed obstacle)
float64[] obstacle_vy # §17: their velocities along Earth y [m/s]
