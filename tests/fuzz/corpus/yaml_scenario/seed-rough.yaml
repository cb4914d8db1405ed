# Thesis §4.2: 100 boxes placed and oriented at random in a 10 × 4 m area; no box point rises
# more than the wheel radius (0.124 m) above the ground. The layout depends on --seed.
terrain:
  kind: rough
  count: 100
  area: [10.0, 4.0]     # x (driving direction) × y, m
  x_start: 1.0          # rear edge of the area, m ahead of the robot's start
  half_size: [0.05, 0.3]
  max_protrusion: 0.124 # m: the wheel radius
  max_tilt: 0.4         # rad about x and y; yaw is uniform
