description: the tendon node of joint 2 goes silent for 200 ms mid-task; the host must hold and latch
seed: 4
bus:
  - {kind: silence, node: 2, start_s: 1.0, end_s: 1.2}
