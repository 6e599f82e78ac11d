# Soft grasp of a sponge (run with config/scenarios/gripper_sponge.yaml). Open both fingertips
# (joint 3 to -108 / +108 deg), close them on the sponge at the lock tension (40 N: the contact,
# 2.3 N at each tip, opens no joint), then make both fingers soft (15 N). The sponge is then
# pushed into the hand: at 15 N a ring holds 2 r T = 180 N.mm; the contact's 544 and 346 N.mm on
# joints 1 and 2 lift their rings past the 1 mm tooth height and they turn (the fingers conform,
# about 11 deg each). plcd reports ring_tipping, no fault, and joints 1 and 2 of each finger
# uncertain (teeth may have skipped); joint 3 stays known and right.
#
# Why the fingers close one after the other with move_joint, and only then go soft: a joint move
# needs the chain's other groups at their lock_tension_min_n (30 N), so a soft finger cannot
# close; and a goal's joints that end uncertain fail the run, so the closing moves joint 3 only
# (reconfigure names every joint of the chain).
name: gripper_soft_grasp
steps:
  - move_joint: {chain: left, joint: 3, q_deg: -108}
  - move_joint: {chain: right, joint: 3, q_deg: 108}
  - wait: {seconds: 0.5}
  - move_joint: {chain: left, joint: 3, q_deg: 0}
  - move_joint: {chain: right, joint: 3, q_deg: 0}
  - stiffness: {chain: left, tension_n: soft}
  - stiffness: {chain: right, tension_n: soft}
  - wait: {seconds: 4.0}
