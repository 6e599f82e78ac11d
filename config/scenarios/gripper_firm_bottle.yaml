description: >
  The paper's 2 kg water bottle (19.6 N), lifted in the firm grasp of
  config/tasks/gripper_firm_grasp.yaml (stiffened by 4.9 s): half of its weight on each fingertip,
  coming on from 5.5 s, fully from 5.8 s to 15.8 s (10 s), set down by 16.1 s.
seed: 6
loads:
  - {chain: left,  force_n: [0, 0, -9.8], profile: [[5.5, 0], [5.8, 1], [15.8, 1], [16.1, 0]]}
  - {chain: right, force_n: [0, 0, -9.8], profile: [[5.5, 0], [5.8, 1], [15.8, 1], [16.1, 0]]}
