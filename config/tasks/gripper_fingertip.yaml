# Fingertip rotation on the right finger: free only the last unit, turn it one tooth.
name: gripper_fingertip
steps:
  - move_joint: {chain: right, joint: 3, q_deg: 36}
