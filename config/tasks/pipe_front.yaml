# Configure the pipe robot's last unit (joint 16) by two teeth; the rear group stays locked.
name: pipe_front
steps:
  - move_joint: {chain: pipe, joint: 16, q_deg: 108}
