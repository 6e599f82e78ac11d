# The walking-skeleton job: the five-unit arm from all joints at 0 deg to a target, by
# sequential reconfiguration (288 deg is reached as -72 deg, the short way round).
name: arm_reconfigure
description: reconfigure the five-unit arm from zero to [36, 72, 0, 288, 144] deg
steps:
  - reconfigure: {chain: arm, q_deg: [36, 72, 0, 288, 144]}
