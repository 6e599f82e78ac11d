# Firm grasp of the paper's 1 kg weight by its handle (run with config/scenarios/gripper_firm_weight.yaml):
# close both fingertips on the handle, stiffen both fingers to the firm preset (50 N) with the
# load declared, and hold it 10 s. Expect no ring_tipping, the estimate equal to the simulator's,
# exit 0.
#
# The shape, chosen with the lever model as for the bottle (gripper_firm_grasp.yaml): 4.9 N down
# at each fingertip; of the tooth configurations whose fingertips face each other 20-30 mm apart
# (the handle), the one whose worst joint needs the least tension, T = 1.25 M_open / (2 r):
# left [0, 0, 36] / right [0, 0, 324] deg (the fingertips turned a tooth, 27.8 mm apart), with
# 296, 262, 170 N.mm on joints 1-3: 30.9, 27.3, 17.7 N. The fingers closed straight (all 0 deg,
# 25.4 mm) need 31.3 N, nearly as little, but the turned tips win. At firm 50 N the thresholds
# are 19.8, 22.4, 34.7 N: four times the load.
name: gripper_firm_weight
steps:
  - reconfigure: {chains: {left: [0, 0, 36], right: [0, 0, 324]}}
  - stiffness: {chain: left, tension_n: firm, load: {chain: left, force_n: [0, 0, -4.9]}}
  - stiffness: {chain: right, tension_n: firm, load: {chain: right, force_n: [0, 0, -4.9]}}
  - wait: {seconds: 11.5}
