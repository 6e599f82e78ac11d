description: >
  The paper's 1 kg weight (9.8 N), lifted by its handle in the firm grasp of
  config/tasks/gripper_firm_weight.yaml: half on each fingertip, coming on from 3.0 s, fully from
  3.3 s to 13.3 s (10 s), set down by 13.6 s.
seed: 7
loads:
  - {chain: left,  force_n: [0, 0, -4.9], profile: [[3.0, 0], [3.3, 1], [13.3, 1], [13.6, 0]]}
  - {chain: right, force_n: [0, 0, -4.9], profile: [[3.0, 0], [3.3, 1], [13.3, 1], [13.6, 0]]}
