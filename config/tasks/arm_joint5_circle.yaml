# Independent joint rotation #1 of the paper (#1 turns the top-most unit, joint 5; #5 the
# bottom one, joint 1): joint 5 through all ten teeth, the tool tip tracing a circle.
# The arm first goes to this run's start configuration (each of the five runs has its own),
# then turns joint 5 one tooth (36 deg) per step while joints 1, 2, 3, 4 stay locked.
# After every tooth the tip stands on one circle about joint 5's axis, radius 7.7 mm
# (the one circle the last unit's 30 deg bend can draw);
# after the tenth tooth the arm is back at the start configuration.
name: arm_joint5_circle
description: joint 5 of the five-unit arm through ten teeth from [72, 144, 216, 288, 0] deg, the tip tracing a circle
steps:
  - reconfigure: {chain: arm, q_deg: [72, 144, 216, 288, 0]}
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 1
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 2
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 3
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 4
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 5
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 6
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 7
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 8
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 9
  - rotate_joint: {chain: arm, joint: 5, delta_deg: 36}   # tooth 10
