description: >
  The pipe robot pushed 300 mm into a pipe (1.5 s to 7.5 s): 200 mm straight, then a 20° bend of
  radius 200 mm out of the plane of the robot's zig-zag, then 60 mm straight to its far end. At
  the end the front three units are out of the far end, where a screw waits for joint 16 (free
  for half a turn, then seating). radius_mm is how far a unit's exit may be from the centreline
  (the bore less the unit's own radius): the robot's straight zig-zag (±7.7 mm) fits the straight
  part, the bend only once the slack rear has conformed. The wall is compliant (1 N/mm at a unit:
  a hose, not a steel tube).
seed: 5
pipe:
  chain: pipe
  centerline_mm: [[7.7, 0, 300], [7.7, 0, 500], [7.7, 0.2, 508.7], [7.7, 0.8, 517.4],
                  [7.7, 1.7, 526.1], [7.7, 3, 534.7], [7.7, 4.7, 543.3], [7.7, 6.8, 551.8],
                  [7.7, 9.3, 560.1], [7.7, 12.1, 568.4], [7.7, 32.6, 624.8]]
  radius_mm: 10
  wall_stiffness_n_per_mm: 1
  feed: [[1.5, 0], [7.5, 300]]
screws:
  - {chain: pipe, joint: 16, run_torque_nmm: 10, seat_after_deg: 180, seat_stiffness_nmm_per_rad: 300}
