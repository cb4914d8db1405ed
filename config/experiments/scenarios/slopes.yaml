# Thesis §5.4.2: the moving-block scenario of §4.3 used as slowly changing slopes for the
# attitude controller (eq. 4.1, A = 0.125 m, 0..0.25 m). A low frequency (0.2 Hz) makes the
# blocks tilt the support plane slowly, the low-frequency disturbance the attitude controller
# is meant to reject. The phase delays (0, 0.4, 0.8, 1.2 rad after π/2) hold each block at
# ground level for 0, 0.32, 0.64, 0.95 s before it starts (§4.3: the phase offset delays each
# box), so the support plane tilts as they drift apart.
terrain:
  kind: moving_blocks
  amplitude: 0.125
  frequency: 0.2
  phase: [1.5707963267948966, 1.9707963267948966, 2.3707963267948966, 2.7707963267948966]
  offset: -0.125
  half_size: [0.2, 0.2]
  start: 3.0          # s: the blocks rest at ground level while the robot is homed; the
                      # experiment starts the controller at this time too
