motor_pd:
  '*': [.nan, -5]
  knee*: [1]
q_init:
  knee_pitch_1: abc
