motor_pd:
  '*': [100, 5]
q_init:
  knee_pitch_1: 1.0
