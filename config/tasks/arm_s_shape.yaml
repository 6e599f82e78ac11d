# S-shape from a random start (the paper's fig. point_reach E). The five-unit arm first goes to a
# random tooth configuration, drawn reproducibly with numpy:
#     numpy.random.default_rng(8).integers(0, 10, size=5) * 36  ->  [252, 108, 72, 324, 36] deg
# then reconfigures, one joint at a time, to the S: joint 3 at 180 deg (half a turn, five teeth),
# the others at 0 deg, so the backbone stays in one plane but reverses its bend once: units 1-2
# curl 60 deg one way, units 3-5 90 deg back the other way (bend directions + + - - -).
# arm_c_shape.yaml starts from the same random configuration.
name: arm_s_shape
description: the five-unit arm from a random configuration (seed 8) to an S-shape, [0, 0, 180, 0, 0] deg
steps:
  - reconfigure: {chain: arm, q_deg: [252, 108, 72, 324, 36]}   # the random start
  - reconfigure: {chain: arm, q_deg: [0, 0, 180, 0, 0]}         # the S
