description: >
  A 2 kg bottle (19.6 N) hangs in the firmly grasped gripper, half on each fingertip, for two
  seconds. At 40 N lock tension the lever model says the proximal joints of each finger open
  (thresholds 7.8 and 8.8 N for 9.8 N at the tip): the tendons stretch and the host warns.
seed: 1
duration_s: 3.5
loads:
  - {chain: left,  force_n: [0, 0, -9.8], profile: [[0.5, 0], [1.0, 1], [2.5, 1], [3.0, 0]]}
  - {chain: right, force_n: [0, 0, -9.8], profile: [[0.5, 0], [1.0, 1], [2.5, 1], [3.0, 0]]}
