# scripts/soak: the rough field of §4.2 (rough.yaml), driven back and forth for as long as the
# soak lasts: forward until the base passes x = 11.5 m, backward until it passes x = -0.5 m.
# 100 boxes placed and oriented at random in a 10 × 4 m area starting 1 m ahead of the robot;
# no box point rises more than the wheel radius (0.124 m). The layout depends on --seed.
terrain:
  kind: rough
  count: 100
  area: [10.0, 4.0]     # x (driving direction) × y, m
  x_start: 1.0          # rear edge of the area, m ahead of the robot's start
  half_size: [0.05, 0.3]
  max_protrusion: 0.124 # m: the wheel radius
  max_tilt: 0.4         # rad about x and y; yaw is uniform
