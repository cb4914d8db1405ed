# A ramp rising along +x with a 10° slope (0.1745 rad), 1 m ahead of the robot, 3 m long, then flat.
terrain:
  kind: ramp
  slope: 0.17453292519943295
  x_start: 1.0
  length: 3.0
