# Output of one vessel's guidance node at control step k: spec (G3)-(G5), (G9), (F1),
# with diagnostics. SI units; vectors are [x, y].

# header.stamp: t_k (sim time).
std_msgs/Header header

uint32 vessel_id     # 1-based
uint64 k             # control-step index

float64 u_d          # surge-speed command after the (G9) limits [m/s]
float64 r_d          # yaw-rate command after the (G9) limits [rad/s]
float64 u_d_raw      # surge-speed command before the limits [m/s]
float64 r_d_raw      # yaw-rate command before the limits [rad/s]
bool u_sat           # u_d was clipped
bool r_sat           # r_d was clipped

float64 u_dc         # filtered surge command x_f[k] (F1) [m/s]; the controller tracks it
float64 r_dc         # filtered yaw-rate command (F1) [rad/s]
float64 u_dc_dot     # its derivative (x_c - x_f)/T_f [m/s^2]
float64 r_dc_dot     # its derivative [rad/s^2]

float64[2] e         # distributed error E_i (G3), Earth frame [m]
float64[2] z         # body-frame error z_i = R^T E_i (G4) [m]
float64[2] q         # constrained error q_i (G4), body frame [m]
float64[2] z_if      # repulsion term z_if (A5), Earth frame [m]
float64 pi           # Pi_i = sqrt(|q|^2 + eps_i^2) (G4) [m]

bool vessel_active   # some inter-vessel potential gradient (A2) is non-zero
bool obstacle_active # some obstacle lies within Ro_hi (A3)

uint32 dropped       # input messages rejected so far (NaN/inf fields, sender outside the fleet)

# Spec §16.2: classes of the communication neighbours' newest usable broadcasts at step k
# (with ideal links every neighbour is fresh and every age 0).
uint32 n_fresh       # neighbours with age <= stale_after
uint32 n_stale       # stale_after < age <= lost_after (kept, dead-reckoned)
uint32 n_lost        # age > lost_after or never heard (edge dropped)
float64 max_age      # largest age of a heard neighbour's broadcast [s]; -1 if none was heard
