description: >
  A 2 kg bottle (19.6 N) hangs in the grasped gripper, half on each fingertip, for a second and a
  half, after the fingertip turn. At the 40 N lock tension the lever model says the proximal
  joints of each finger open (thresholds 7.8 and 8.8 N for 9.8 N at the tip): the tendons stretch,
  the host reports the rings tipping (not far enough to let the teeth go) and they reseat.
seed: 1
duration_s: 4.0
loads:
  - {chain: left,  force_n: [0, 0, -9.8], profile: [[1.6, 0], [2.0, 1], [3.5, 1], [3.8, 0]]}
  - {chain: right, force_n: [0, 0, -9.8], profile: [[1.6, 0], [2.0, 1], [3.5, 1], [3.8, 0]]}
