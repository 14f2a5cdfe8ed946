# The quantized input of one vessel at control step k, spec (Q1). The wire carries the integer
# levels: the plant applies Q(tau_u) = n_u o_u [N] and Q(tau_r) = n_r o_r [N m], held for
# [t_k, t_k + dt_ctrl].

# header.stamp: t_k (sim time).
std_msgs/Header header

uint32 vessel_id     # 1-based
uint64 k             # control-step index

int64 n_u            # surge-force level
int64 n_r            # yaw-moment level
float64 o_u          # surge quantization step [N]
float64 o_r          # yaw quantization step [N m]
