# Seat a screw with the pipe robot's last unit: drive joint 16 through the shaft, torque-limited,
# until the screw holds at its seat torque (with config/scenarios/pipe_screw.yaml it seats after
# half a turn), then relock the joint on the nearest tooth.
name: pipe_screw
steps:
  - screw: {chain: pipe, joint: 16, direction: tighten, max_turns: 2, seat_torque_nmm: 150}
