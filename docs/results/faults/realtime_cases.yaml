# One case per row of spec §16.4 (a subset of usv_tools/data/faults_cases.yaml, same definitions),
# for the realtime campaign over the virtual network (usvf faults default --mode realtime --hosts netns).
cases:
  - {check: {criteria: [formation, pairs, obstacles, quantized]}, comms: {loss: 0.1, seed: 1}, name: loss10_seed1}
  - {check: {criteria: [pairs, obstacles], formation_rms_max: 1.0}, comms: {loss: 0.3, seed: 1}, name: loss30_seed1}
  - {check: {criteria: [pairs, obstacles], formation_rms_max: 1.0}, comms: {delay: 0.2, jitter: 0.05, seed: 1}, name: delay0.2_jitter0.05_seed1}
  - {check: {criteria: [pairs, obstacles], rejoin_ideal: {t1: 70.0, within: 30.0}}, comms: {outages: [{t0: 60.0, t1: 70.0, vessels: [3]}]}, name: outage_vessel3_60-70}
  - {check: {criteria: [pairs, obstacles]}, comms: {outages: [{from: 1, t0: 40.0, t1: 60.0}]}, name: leader_lost_40-60}
  - {check: {criteria: [pairs, obstacles], rejoin: {t1: 110.0, vessel: 4, within: 40.0}, rest: {t0: 100.0, t1: 110.0, vessel: 4}}, comms: {node_faults: [{node: guidance, t0: 100.0, t1: 110.0, vessel: 4}]}, name: guidance4_stopped_100-110}
  - {check: {criteria: [pairs], own_slot_rms_max: 0.5}, comms: {loss: 1.0}, name: total_loss}
