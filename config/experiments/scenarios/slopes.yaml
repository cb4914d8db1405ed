# Thesis §5.4.2: the moving-block scenario of §4.3 used as slowly changing slopes for the
# attitude controller (eq. 4.1, A = 0.125 m, 0..0.25 m). A low frequency (0.2 Hz) makes the
# blocks tilt the support plane slowly, the low-frequency disturbance the attitude controller
# is meant to reject. The phase delays are small (0, 0.4, 0.8, 1.2 rad after π/2) so every
# block starts near ground level (0, 0.010, 0.039, 0.08 m) and the support plane tilts as they
# drift apart.
terrain:
  kind: moving_blocks
  amplitude: 0.125
  frequency: 0.2
  phase: [1.5707963267948966, 1.9707963267948966, 2.3707963267948966, 2.7707963267948966]
  offset: -0.125
  half_size: [0.2, 0.2]
