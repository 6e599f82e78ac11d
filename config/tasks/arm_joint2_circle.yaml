# Independent joint rotation #4 of the paper (#1 turns the top-most unit, joint 5; #5 the
# bottom one, joint 1): joint 2 through all ten teeth, the tool tip tracing a circle.
# The arm first goes to this run's start configuration (each of the five runs has its own),
# then turns joint 2 one tooth (36 deg) per step while joints 1, 3, 4, 5 stay locked.
# After every tooth the tip stands on one circle about joint 2's axis, radius 85.9 mm
# (the joints beyond it at 0 deg, so units 2-5 curl in one plane, far off the axis);
# after the tenth tooth the arm is back at the start configuration.
name: arm_joint2_circle
description: joint 2 of the five-unit arm through ten teeth from [72, 0, 0, 0, 0] deg, the tip tracing a circle
steps:
  - reconfigure: {chain: arm, q_deg: [72, 0, 0, 0, 0]}
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 1
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 2
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 3
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 4
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 5
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 6
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 7
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 8
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 9
  - rotate_joint: {chain: arm, joint: 2, delta_deg: 36}   # tooth 10
