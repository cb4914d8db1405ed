# Thesis §4.1, Fig. 4.1a: the robot lifted and locked in the air (fixed base), so the leg's
# step response is that of the mass-spring-damper alone. chiron-sim-hal holds the base at its
# spawn pose raised by lift_height (m); the legs hang free.
terrain:
  kind: flat
fixed_base: true
lift_height: 0.4
