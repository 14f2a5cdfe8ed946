# The cases of spec §16.4 (usvf faults SCENARIO; a user may give their own file with --cases).
#
# Each case: name, comms (the scenario's `comms:` section for this run; replaces the scenario's own;
# an outage may say `from: v` for "every broadcast sent by v", expanded to links [[v, j], ...] for
# every other vessel j of the fleet), and check: what must hold (targets of §16.4, never loosened):
#   criteria: [formation, pairs, obstacles, quantized]   pass criteria of §12 that must pass
#   formation_rms_max: x            every follower's RMS ||e_i|| over the last ss_window < x m
#   own_slot_rms_max: x             every vessel's (leader included) RMS ||p_i - p_0 - p_id|| < x m
#   rejoin_ideal: {t1, within}      every follower within conv_thresh of its position in the ideal-link
#                                   run (held conv_hold) at some time <= t1 + within
#   rest: {vessel, t0, t1}          |u| <= 0.05 m/s from some time <= min(t0 + cmd_lost_after + 10 s, t1) until t1
#   rejoin: {vessel, t1, within}    ||e_vessel|| <= conv_thresh (held conv_hold) from some time <= t1 + within
cases:
  - {name: loss10_seed1, comms: {seed: 1, loss: 0.1}, check: {criteria: [formation, pairs, obstacles, quantized]}}
  - {name: loss10_seed2, comms: {seed: 2, loss: 0.1}, check: {criteria: [formation, pairs, obstacles, quantized]}}
  - {name: loss10_seed3, comms: {seed: 3, loss: 0.1}, check: {criteria: [formation, pairs, obstacles, quantized]}}
  - {name: loss30_seed1, comms: {seed: 1, loss: 0.3}, check: {criteria: [pairs, obstacles], formation_rms_max: 1.0}}
  - {name: loss30_seed2, comms: {seed: 2, loss: 0.3}, check: {criteria: [pairs, obstacles], formation_rms_max: 1.0}}
  - {name: loss30_seed3, comms: {seed: 3, loss: 0.3}, check: {criteria: [pairs, obstacles], formation_rms_max: 1.0}}
  - {name: delay0.05, comms: {delay: 0.05}, check: {criteria: [pairs, obstacles], formation_rms_max: 1.0}}
  - {name: delay0.2_jitter0.05_seed1, comms: {seed: 1, delay: 0.2, jitter: 0.05},
     check: {criteria: [pairs, obstacles], formation_rms_max: 1.0}}
  - {name: delay0.2_jitter0.05_seed2, comms: {seed: 2, delay: 0.2, jitter: 0.05},
     check: {criteria: [pairs, obstacles], formation_rms_max: 1.0}}
  - {name: outage_vessel3_60-70, comms: {outages: [{t0: 60.0, t1: 70.0, vessels: [3]}]},
     check: {criteria: [pairs, obstacles], rejoin_ideal: {t1: 70.0, within: 30.0}}}
  - {name: leader_lost_40-60, comms: {outages: [{t0: 40.0, t1: 60.0, from: 1}]},
     check: {criteria: [pairs, obstacles]}}
  - {name: leader_lost_40-60_loss30, comms: {seed: 1, loss: 0.3, outages: [{t0: 40.0, t1: 60.0, from: 1}]},
     check: {criteria: [pairs, obstacles]}}
  - {name: guidance4_stopped_100-110, comms: {node_faults: [{t0: 100.0, t1: 110.0, vessel: 4, node: guidance}]},
     check: {criteria: [pairs, obstacles], rest: {vessel: 4, t0: 100.0, t1: 110.0},
             rejoin: {vessel: 4, t1: 110.0, within: 40.0}}}
  - {name: total_loss, comms: {loss: 1.0}, check: {criteria: [pairs], own_slot_rms_max: 0.5}}
