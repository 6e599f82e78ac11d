# Two-finger gripper: chains left/right, three units per finger, a tendon per joint,
# one shaft per finger. The fingers stand 160 mm apart on the palm (x = -80 and +80 mm), facing
# each other: at all joints 0 deg each curls a quarter turn toward the other, the fingertips
# (10 mm tools) pointing at each other 25 mm apart; turning joint 1 opens a finger. Soft grasp:
# low tension, the rings tip on contact; firm grasp: high tension; fingertip rotation: free only
# the last unit.
name: gripper
control_rate_hz: 250
bus:
  bitrate: 1000000
  status_rate_hz: 100
  heartbeat_rate_hz: 10
  node_watchdog_s: 0.1
safety:
  heartbeat_timeout_s: 0.35
  telemetry_timeout_s: 0.05
# Named lock tensions for stiffness steps (stiffness: {tension_n: firm}). Each lies within every
# group's [engage_tension_n, max_tension_n]:
#   soft   15 N: above engage (10 N), so the rings stay meshed, but below lock_tension_min_n
#                (30 N): a soft group yields to contact (lever model: F_th = 0.6 T = 9 N for the
#                paper's unit) and no other joint of its chain may move meanwhile.
#   medium 30 N: the paper's lowest push-test tension (thresholds measured 14-19 N).
#   firm   50 N: the paper's highest push-test tension (thresholds 28-33 N) and the 50 N per
#                segment of its multi-segment stiffness experiments.
stiffness_presets_n: {soft: 15, medium: 30, firm: 50}
chains:
  - name: left
    unit_defaults: &unit {length_mm: 30, beta_deg: 30, teeth: 10}
    units: [{}, {}, {}]
    tool_mm: [0, 0, 10]
    base: {position_mm: [-80, 0, 0], rpy_deg: [0, 0, 0]}
    shaft: &shaft {node_id: 17, max_speed_deg_s: 180, max_accel_deg_s2: 720, max_jerk_deg_s3: 7200,
                   torque_limit_nmm: 150}
    tendon_groups:
      - &tendon {name: left_j1, joints: [1], node_id: 1,
                 released_position_mm: 0.0, slack_position_mm: 2.0, locked_position_mm: 4.0,
                 stiffness_n_per_mm: 20, engage_tension_n: 10, lock_tension_min_n: 30, max_tension_n: 60,
                 max_speed_mm_s: 20, max_accel_mm_s2: 200, max_jerk_mm_s3: 4000}
      - {<<: *tendon, name: left_j2, joints: [2], node_id: 2}
      - {<<: *tendon, name: left_j3, joints: [3], node_id: 3}
  - name: right
    unit_defaults: *unit
    units: [{}, {}, {}]
    tool_mm: [0, 0, 10]
    base: {position_mm: [80, 0, 0], rpy_deg: [0, 0, 180]}  # turned to face the left finger
    shaft: {<<: *shaft, node_id: 18}
    tendon_groups:
      - {<<: *tendon, name: right_j1, joints: [1], node_id: 4}
      - {<<: *tendon, name: right_j2, joints: [2], node_id: 5}
      - {<<: *tendon, name: right_j3, joints: [3], node_id: 6}
