# Insert the pipe robot into a bent pipe compliantly, then screw with the stiffened front
# (with config/scenarios/pipe_insert.yaml, which pushes the base in from 1.5 s to 7.5 s).
# - the rear group (joints 1-13) slack: the wall turns its joints as the bend needs; they are
#   uncertain from then on (dead reckoning cannot follow them) unless a locate step measures the tip;
# - the rear stiffened to firm: its rings relock on the teeth nearest to where they conformed;
# - joints 14 and 15 set the approach (the front is out of the pipe's far end by then);
# - joint 16 drives the screw to its seat torque.
name: pipe_insert_and_screw
steps:
  - stiffness: {chain: pipe, groups: [rear], tension_n: slack}
  - wait: {seconds: 7.5}
  - stiffness: {chain: pipe, groups: [rear], tension_n: firm}
  - move_joint: {chain: pipe, joint: 14, q_deg: 216}
  - move_joint: {chain: pipe, joint: 15, q_deg: 144}
  - screw: {chain: pipe, joint: 16, direction: tighten, max_turns: 2, seat_torque_nmm: 150}
