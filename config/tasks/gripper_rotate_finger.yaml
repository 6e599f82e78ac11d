# Whole-finger rotation while holding (paper fig:demo C; run with config/scenarios/gripper_hold_weight.yaml):
# grasp the 1 kg weight's handle as gripper_firm_weight.yaml does (firm, the load declared on
# each finger), then free only the right finger's joint 1 and turn the whole finger a tooth about
# its base, 0 -> 36 deg, holding. Joint 1's axis is vertical, along the weight: the turn leaves
# the moments on the locked joints 2 and 3 as they are, 262 and 170 N.mm (27.3 and 17.7 N with the
# 1.25 safety factor, against firm's 50 N). Expect no ring_tipping, the estimate right, exit 0.
name: gripper_rotate_finger
steps:
  - reconfigure: {chains: {left: [0, 0, 36], right: [0, 0, 324]}}
  - stiffness: {chain: left, tension_n: firm, load: {chain: left, force_n: [0, 0, -4.9]}}
  - stiffness: {chain: right, tension_n: firm, load: {chain: right, force_n: [0, 0, -4.9]}}
  - wait: {seconds: 1.2}
  - move_joint: {chain: right, joint: 1, q_deg: 36}
  - wait: {seconds: 0.5}
