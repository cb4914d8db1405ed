# Flat ground plane at z = 0, no disturbance.
terrain:
  kind: flat
