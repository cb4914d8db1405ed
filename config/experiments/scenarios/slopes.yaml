# Thesis §5.4.2: the moving-block scenario of §4.3 used as slowly changing slopes for the
# attitude controller (eq. 4.1, A = 0.125 m, 0..0.25 m). A low frequency (0.2 Hz) makes the
# blocks tilt the support plane slowly, the low-frequency disturbance the attitude controller
# is meant to reject.
terrain:
  kind: moving_blocks
  amplitude: 0.125
  frequency: 0.2
  phase: [1.5707963267948966, 2.356194490192345, 3.141592653589793, 3.9269908169872414]
  offset: -0.125
  half_size: [0.2, 0.2]
