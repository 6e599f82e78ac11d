description: >
  The pipe wall pushes sideways on the robot's front (the exit of unit 14) while the front joints
  are configured: below the rear group's threshold the chain stays firm. (The straight robot puts
  unit 14 some 400 mm from joint 1: at the rear's 45 N, 2 r T = 540 N·mm opens joint 1 at about
  1.35 N there.)
seed: 2
loads:
  - {chain: pipe, unit: 14, force_n: [0, 1, 0], profile: [[0.0, 0], [0.5, 1], [10.0, 1]]}
