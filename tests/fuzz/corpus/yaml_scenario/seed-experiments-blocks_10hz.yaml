# Thesis §4.3, eq. 4.1 at the thesis's own setting: g(t) = A sin(2π f t − φ_i) − p with
# A = 0.125 m, p = −0.125 m (ground level to 0.25 m) and f = 10 Hz.
terrain:
  kind: moving_blocks
  amplitude: 0.125
  frequency: 10.0
  phase: [1.5707963267948966, 2.356194490192345, 3.141592653589793, 3.9269908169872414]
  offset: -0.125
  half_size: [0.2, 0.2]
  start: 3.0          # s: the blocks rest at ground level while the robot is homed; the
                      # experiment starts the controller at this time too
