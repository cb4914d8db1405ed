# Thesis §4.1, Fig. 4.1a: the robot lifted and locked in the air (fixed base), so the leg's
# step response is that of the mass-spring-damper alone. This needs a fixed-base option in
# chiron-sim-hal; `fixed_base` is that request. Until the simulator supports it, it rejects this
# file and `chiron-experiment step-lifted` stops with the simulator's error.
terrain:
  kind: flat
fixed_base: true
