# Firm grasp of the paper's 2 kg water bottle (run with config/scenarios/gripper_firm_bottle.yaml):
# close both fingers to the holding shape, stiffen each to the tension that holds the bottle's
# weight (auto, with the load declared), and hold it 10 s. Expect no ring_tipping, the estimate
# equal to the simulator's, exit 0.
#
# The shape, chosen with the lever model. The bottle's 19.6 N hangs half on each fingertip:
# 9.8 N down at the tool tip. Of the 1000 tooth configurations of a finger (the other mirrored,
# q_right = -q_left) we keep those whose fingertips face each other (the tool axis within 45 deg
# of the line between the tips) 20-60 mm apart (the bottle's neck and cap), and take the one whose
# worst joint needs the least tension: T = SF * M_open / (2 r), SF 1.25, r 6 mm. That is
# left [36, 252, 72] / right [324, 108, 288] deg (tips 59 mm apart, 78.6 mm above the palm):
# opening moments 437, 360, 257 N.mm on joints 1-3, so 45.5, 37.5, 26.8 N — within firm (50 N)
# and the 60 N maximum; at 50 N the joints' thresholds are 13.5, 16.3, 22.8 N against 9.8 N.
# The fingers closed straight at each other (all joints 0 deg, tips 25 mm apart) put 601 N.mm on
# joint 1: it would need 62.6 N, more than any tendon may pull (the dry run refuses that grasp).
# Joint 1 carries the most in every shape: the fingertips meet between bases 160 mm apart, so the
# weight's lever about joint 1 is never much below 45 mm.
name: gripper_firm_grasp
steps:
  - reconfigure: {chains: {left: [36, 252, 72], right: [324, 108, 288]}}
  - stiffness: {chain: left, tension_n: auto, load: {chain: left, force_n: [0, 0, -9.8]}}
  - stiffness: {chain: right, tension_n: auto, load: {chain: right, force_n: [0, 0, -9.8]}}
  - wait: {seconds: 11.5}
