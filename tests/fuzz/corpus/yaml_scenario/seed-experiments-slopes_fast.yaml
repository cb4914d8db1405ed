# Thesis §5.4.2, "additional simulations with higher frequencies on Eq. 4.1": the slopes of
# `slopes.yaml` at 0.2 Hz (a 5 s period, faster than the attitude controller's ≈ 7.3 s
# settling time, eq. 5.7). The phase delays hold each block at ground level for 0, 0.32,
# 0.64, 0.95 s before it starts.
terrain:
  kind: moving_blocks
  amplitude: 0.125
  frequency: 0.2
  phase: [1.5707963267948966, 1.9707963267948966, 2.3707963267948966, 2.7707963267948966]
  offset: -0.125
  half_size: [0.2, 0.2]
  start: 3.0          # s: the blocks rest at ground level while the robot is homed; the
                      # experiment starts the controller at this time too
