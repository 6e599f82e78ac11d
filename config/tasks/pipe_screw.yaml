# Drive the pipe robot's last unit round twice (five steps of +144 deg, each the short way),
# as for screwing; with config/scenarios/pipe_screw.yaml the screw seats and the shaft stalls.
name: pipe_screw
steps:
  - move_joint: {chain: pipe, joint: 16, q_deg: 144}
  - move_joint: {chain: pipe, joint: 16, q_deg: 288}
  - move_joint: {chain: pipe, joint: 16, q_deg: 72}
  - move_joint: {chain: pipe, joint: 16, q_deg: 216}
  - move_joint: {chain: pipe, joint: 16, q_deg: 0}
