# Thesis §5.4.2: the moving-block scenario of §4.3 used as slowly changing slopes for the
# attitude controller (eq. 4.1, A = 0.125 m, 0..0.25 m). The thesis gives no frequency; the
# attitude controller (K_p 0.8, ζ 0.7) settles in t_s = 4.6 / (ζ √K_p) ≈ 7.3 s (eq. 5.7), so
# it can reject a disturbance whose period is well above that: 0.05 Hz (20 s, about three
# settling times). `slopes_fast.yaml` (0.2 Hz) is the "higher frequencies" run of §5.4.2.
# The phase delays (0, 0.4, 0.8, 1.2 rad after π/2) hold each block at ground level for 0,
# 1.3, 2.5, 3.8 s before it starts (§4.3: the phase offset delays each box), so the support
# plane tilts as they drift apart.
terrain:
  kind: moving_blocks
  amplitude: 0.125
  frequency: 0.05
  phase: [1.5707963267948966, 1.9707963267948966, 2.3707963267948966, 2.7707963267948966]
  offset: -0.125
  half_size: [0.2, 0.2]
  start: 3.0          # s: the blocks rest at ground level while the robot is homed; the
                      # experiment starts the controller at this time too
