name: "meeting"
sim:
  T: 120.0
  dt_plant: 0.005
  dt_ctrl: 0.01
vessels:
  m_u: [12.9, 25.8, 38.7, 51.6, 64.5]
  m_r: [1.38, 2.76, 4.14, 5.52, 6.9]
  m_v: [16.9, 33.8, 50.7, 67.6, 84.5]
  X_uuu: 5.87
  X_uu: 1.33
  X_u: 0.72
  m_23: 1.0948
  N_rr: 0.75
  N_r: 1.9
  N_vr: 0.08
  Y_v: 0.8897
  Y_vv: 36.47
  Y_rv: 0.805
disturbance:
  A_u: 1.0
  A_v: 1.0
  A_r: 1.0
current:
  u_c: 0.1
  phi_c_deg: 30.0
  known: true
reference:
  x0: 0.0
  vx: 1.0
  y0: -2.61
  vy: 1.12
formation:
  base: [[0.0, 0.0], [-10.5, 0.0], [0.0, -10.5], [-21.0, 0.0], [0.0, -21.0]]
  amp: [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]
  div: [1.0, 32.0, 32.0, 16.0, 16.0]
  phase: 30.0
init:
  p: [[2.0, 3.0], [2.0, -7.5], [-8.5, 3.0], [-19.0, 3.0], [9.0, -18.0]]
  psi_deg: null
  u: 0.0
  v: 0.0
  r: 0.0
graph:
  A: [[0, 0, 0, 0, 0], [1, 0, 0, 1, 0], [1, 0, 0, 0, 1], [0, 1, 0, 0, 0], [0, 0, 1, 0, 0]]
  a0: [1, 0, 0, 0, 0]
guidance:
  K: [2.0, 2.0]
  delta0: 1.5
  eps: 2.0
  u_min: -0.5
  u_max: 2.5
  r_max: 0.6
  T_f: 0.2
  degree_normalize: true
  neighbor_hand: true
  lead_comp: true
  sway_comp: "injection"
  eps_v: 0.5
apf:
  R_lo: 5.0
  R_hi: 8.0
  inside: "clamp"
  eps_b: 0.05
  Ro_lo: 3.0
  Ro_hi: 10.0
  R_ts: 5.0
  eta_s: 100.0
  rho_min: 0.01
  dg_floor: 1.5
  T_c: 0.02
  T_o: 1.0
# §17: one ship meeting the leader head-on on its lane at 2 m/s (closing 3.5 m/s; they meet at
# p_0(55 s) at t = 55 s); no fixed obstacles.
obstacles: [{p: [128.2617, 141.0431], v: [-1.332, -1.4919]}]
control:
  l_u: 1.0
  l_r: 1.0
  b_u: 0.5
  b_r: 0.5
  eta_u: 2.0
  eta_r: 2.0
  use_dbar: true
  rho_u: 0.5
  rho_r: 0.5
  gamma1: 3.0
  gamma2: 3.0
  gamma3: 3.0
  gamma4: 3.0
  sigma_a: 0.1
  sigma_W: 0.05
  alpha0: 1.0
  alpha_min: 0.2
  alpha_max: 3.0
  sign: "sat"
  phi_b: 0.1
  I_max: 2.0
  tau_u_max: 300.0
  tau_r_max: 60.0
nn:
  c_u: [-1.0, 0.0, 1.0, 2.0, 3.0]
  c_v: [-0.5, 0.0, 0.5]
  c_r: [-1.0, 0.0, 1.0]
  w_u: 1.0
  w_v: 0.5
  w_r: 1.0
quant:
  o_u: 0.1
  o_r: 0.1
metrics:
  ss_window: 30.0
  conv_thresh: 0.5
  conv_hold: 5.0
