# Thesis §5.4.2, "additional simulations with higher frequencies on Eq. 4.1": §4.3's blocks
# (blocks_10hz.yaml: A = 0.125 m, ground level to 0.25 m) at twice the thesis's 10 Hz.
terrain:
  kind: moving_blocks
  amplitude: 0.125
  frequency: 20.0
  phase: [1.5707963267948966, 2.356194490192345, 3.141592653589793, 3.9269908169872414]
  offset: -0.125
  half_size: [0.2, 0.2]
  start: 3.0          # s: the blocks rest at ground level while the robot is homed; the
                      # experiment starts the controller at this time too
