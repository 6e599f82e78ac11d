# 16-unit pipe robot: one tendon (group "rear") serves joints 1-13, joints 14, 15, 16 have
# their own; one shaft. Insert with everything free, stiffen, configure the front three,
# screw with the last unit.
name: pipe_robot
control_rate_hz: 500
bus:
  bitrate: 1000000
  status_rate_hz: 100
  heartbeat_rate_hz: 10
  node_watchdog_s: 0.1
safety:
  heartbeat_timeout_s: 0.35
  telemetry_timeout_s: 0.05
  # the rear tendon runs through 13 joints: its slack position is known to about ±0.2 mm, which
  # at 15 N/mm is ±3 N — a smaller band would read that as rings tipping
  tipping_deadband_n: 3.0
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
  - name: pipe
    unit_defaults: {length_mm: 30, beta_deg: 30, teeth: 10}
    units: [{}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}]
    tool_mm: [0, 0, 0]
    # straight: each unit's 30° bend undone by the next (a zig-zag of ±7.7 mm about x = 7.7 mm)
    initial_q_deg: [0, 180, 0, 180, 0, 180, 0, 180, 0, 180, 0, 180, 0, 180, 0, 180]
    shaft: {node_id: 16, max_speed_deg_s: 180, max_accel_deg_s2: 720, max_jerk_deg_s3: 7200,
            torque_limit_nmm: 300}
    tendon_groups:
      # the rear tendon runs through 13 joints: more travel to lock, and a stiffer pull
      - {name: rear, joints: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13], node_id: 1,
         released_position_mm: 0.0, slack_position_mm: 6.0, locked_position_mm: 9.0,
         stiffness_n_per_mm: 15, engage_tension_n: 10, lock_tension_min_n: 35, max_tension_n: 80,
         max_speed_mm_s: 20, max_accel_mm_s2: 200, max_jerk_mm_s3: 4000}
      - &tendon {name: j14, joints: [14], node_id: 2,
                 released_position_mm: 0.0, slack_position_mm: 2.0, locked_position_mm: 4.0,
                 stiffness_n_per_mm: 20, engage_tension_n: 10, lock_tension_min_n: 30, max_tension_n: 60,
                 max_speed_mm_s: 20, max_accel_mm_s2: 200, max_jerk_mm_s3: 4000}
      - {<<: *tendon, name: j15, joints: [15], node_id: 3}
      - {<<: *tendon, name: j16, joints: [16], node_id: 4}
