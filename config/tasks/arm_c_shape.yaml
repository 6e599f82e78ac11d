# C-shape from a random start (the paper's fig. point_reach E). The five-unit arm first goes to a
# random tooth configuration, drawn reproducibly with numpy:
#     numpy.random.default_rng(8).integers(0, 10, size=5) * 36  ->  [252, 108, 72, 324, 36] deg
# then reconfigures, one joint at a time, to the C: every joint at 0 deg, so each unit bends its
# 30 deg the same way in one plane and the backbone curls into one 150 deg arc (radius 57.3 mm),
# bend directions + + + + +. arm_s_shape.yaml starts from the same random configuration.
name: arm_c_shape
description: the five-unit arm from a random configuration (seed 8) to a C-shape, [0, 0, 0, 0, 0] deg
steps:
  - reconfigure: {chain: arm, q_deg: [252, 108, 72, 324, 36]}   # the random start
  - reconfigure: {chain: arm, q_deg: [0, 0, 0, 0, 0]}           # the C
