# Thesis §4.3, eq. 4.1: one box under each wheel whose top follows
#   g(t) = A sin(2π f t − φ_i) − p
# With A = 0.125 m and p = −0.125 m the top moves between ground level and 0.25 m; φ_i = π/2
# starts a block at ground level, the others are delayed per wheel (Fig. 4.6). The thesis quotes
# 10 Hz; 0.5 Hz is used here as the default test (edit `frequency` for the thesis's value).
terrain:
  kind: moving_blocks
  amplitude: 0.125
  frequency: 0.5
  phase: [1.5707963267948966, 2.356194490192345, 3.141592653589793, 3.9269908169872414]
  offset: -0.125
  half_size: [0.2, 0.2]
