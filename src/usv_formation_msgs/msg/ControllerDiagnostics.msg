# Internals of one vessel's quantized controller at control step k: spec (C1)-(C5).

# header.stamp: t_k (sim time).
std_msgs/Header header

uint32 vessel_id     # 1-based
uint64 k             # control-step index

bool valid_state     # false: no valid state/command for this step, zero levels were sent

float64 tau_u        # commanded surge force before the quantizer (C4) [N]
float64 tau_r        # commanded yaw moment before the quantizer (C4) [N m]
bool sat_u           # surge level clipped at the actuator limit
bool sat_r           # yaw level clipped at the actuator limit
float64 e_u          # surge tracking error u - u_dc (C1) [m/s]
float64 e_r          # yaw-rate tracking error r - r_dc (C1) [rad/s]
float64 s_u          # integral sliding variable, surge (C1) [m/s]
float64 s_r          # integral sliding variable, yaw (C1) [rad/s]
float64 kappa_u      # auxiliary function (C2), surge [m/s^2]
float64 kappa_r      # auxiliary function (C2), yaw [rad/s^2]
float64 alpha_u      # adaptive gain alpha hat used at this step (C5), surge [-]
float64 alpha_r      # adaptive gain alpha hat used at this step (C5), yaw [-]
float64 w_norm_u     # |W hat| of the surge RBF network (C3) [-]
float64 w_norm_r     # |W hat| of the yaw RBF network (C3) [-]
float64 f_hat_u      # RBF estimate W^T h of f_u / m_u (C3) [m/s^2]
float64 f_hat_r      # RBF estimate of f_r / m_r (C3) [rad/s^2]

uint32 dropped       # input messages rejected so far (NaN/inf fields, sender outside the fleet)
