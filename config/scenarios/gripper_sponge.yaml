description: >
  A sponge (a 44 mm ball of dense foam, 1 N/mm: plc_ctrl/sim/loads.py Sponge) is put between the
  opened fingers at 3.6 s, 15 mm off their plane, where the closed fingertips just touch it
  (2.3 N each). From 9 s to 10 s, once the task has made both fingers soft, it is pushed 9 mm
  further into the hand and 5.3 mm toward the palm: the fingertips press 7 mm into it (7 N each),
  joints 1 and 2 of each finger tip open past a tooth height and give (the fingers conform).
seed: 5
objects:
  - {kind: sponge, radius_mm: 22, stiffness_n_per_mm: 1.0, start_s: 3.6,
     path: [[9.0, 0, 15, 57.3], [10.0, 0, 6, 52]]}
