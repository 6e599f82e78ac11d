description: >
  A screw on the pipe robot's last unit: it turns freely for a turn, then seats; driving on
  stalls the shaft at its torque limit and the node latches STALL.
seed: 3
screws:
  - {chain: pipe, joint: 16, run_torque_nmm: 10, seat_after_deg: 180, seat_stiffness_nmm_per_rad: 300}
