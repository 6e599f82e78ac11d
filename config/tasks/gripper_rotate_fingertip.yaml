# Fingertip rotation while holding (paper fig:demo C; run with config/scenarios/gripper_hold_weight.yaml):
# grasp the 1 kg weight's handle as gripper_firm_weight.yaml does (firm, the load declared on
# each finger), then free only the right finger's last unit and turn its fingertip two teeth,
# 324 -> 36 deg, through the straight 0 deg, holding. The dry run and the robot check every tooth
# configuration on the way with the declared 4.9 N: the locked joints 1 and 2 carry at most 300
# and 267 N.mm (at 0 deg), needing 31.3 and 27.8 N with the 1.25 safety factor — firm's 50 N
# holds them (600 N.mm). Expect no ring_tipping, the estimate right, exit 0.
name: gripper_rotate_fingertip
steps:
  - reconfigure: {chains: {left: [0, 0, 36], right: [0, 0, 324]}}
  - stiffness: {chain: left, tension_n: firm, load: {chain: left, force_n: [0, 0, -4.9]}}
  - stiffness: {chain: right, tension_n: firm, load: {chain: right, force_n: [0, 0, -4.9]}}
  - wait: {seconds: 1.2}
  - move_joint: {chain: right, joint: 3, q_deg: 36}
  - wait: {seconds: 0.5}
