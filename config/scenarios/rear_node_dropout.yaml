# Node 2 goes silent on the bus for 200 ms (t = 1.0-1.2 s) while a task runs: its telemetry goes
# stale, and the host must hold and latch FAULT naming node 2. Node 2 is a tendon node on every
# shipped robot, but not the same joint's: on the pipe robot it is joint 14's (group j14; the rear
# group's node is 1, so the file's name is older than what it does), on the five-unit arm joint 2's
# (j2), on the gripper the left finger's joint 2 (left_j2). Run it with a task still moving at 1 s:
#   plcd --config config/pipe_robot.yaml --sim --run config/tasks/pipe_front.yaml \
#        --scenario config/scenarios/rear_node_dropout.yaml --json
#     -> exit 1, FAULT "node 2 (j14): telemetry stale", joint 16 (moving) left uncertain
#   plcd --config config/five_unit_arm.yaml --sim --run config/tasks/arm_reconfigure.yaml \
#        --scenario config/scenarios/rear_node_dropout.yaml --json   (tests/sim/test_sim_loads.py)
#     -> exit 1, FAULT "node 2 (j2): telemetry stale", joint 1 (moving) left uncertain
description: tendon node 2 (the pipe robot's joint 14, the arm's joint 2) goes silent for 200 ms mid-task; the host must hold and latch
seed: 4
bus:
  - {kind: silence, node: 2, start_s: 1.0, end_s: 1.2}
