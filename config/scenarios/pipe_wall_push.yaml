description: >
  The pipe wall pushes sideways on the robot's front (the exit of unit 14) while the front joints
  are configured: below the rear group's threshold the chain stays firm.
seed: 2
loads:
  - {chain: pipe, unit: 14, force_n: [0, 3, 0], profile: [[0.0, 0], [0.5, 1], [10.0, 1]]}
