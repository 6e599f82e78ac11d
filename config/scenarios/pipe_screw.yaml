description: >
  A screw on the pipe robot's last unit: it turns freely for half a turn, then seats (its torque
  rising 300 N·mm per rad turned further).
seed: 3
screws:
  - {chain: pipe, joint: 16, run_torque_nmm: 10, seat_after_deg: 180, seat_stiffness_nmm_per_rad: 300}
