# Flat ground and a lateral push on the base: 300 N along +y for 0.2 s at t = 2 s (world frame,
# at the base's centre of mass).
terrain:
  kind: flat
disturbances:
  - force: [0.0, 300.0, 0.0]
    torque: [0.0, 0.0, 0.0]
    start_s: 2.0
    duration_s: 0.2
