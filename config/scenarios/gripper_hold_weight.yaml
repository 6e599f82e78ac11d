description: >
  The paper's 1 kg weight (9.8 N) held by its handle for in-hand rotation
  (config/tasks/gripper_rotate_fingertip.yaml, gripper_rotate_finger.yaml): half on each
  fingertip, coming on from 2.5 s, fully from 2.8 s on; the share on a finger follows its
  fingertip as it turns.
seed: 8
loads:
  - {chain: left,  force_n: [0, 0, -4.9], profile: [[2.5, 0], [2.8, 1], [3600, 1]]}
  - {chain: right, force_n: [0, 0, -4.9], profile: [[2.5, 0], [2.8, 1], [3600, 1]]}
