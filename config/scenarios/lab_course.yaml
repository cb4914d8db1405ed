# Thesis chapter 6 (§6.1, Fig. 6.1): the laboratory's two-lane course: a large bump on the
# left lane, a ramp on the right lane into a row of bricks with gaps (the left lane has two
# smaller bumps meanwhile), then two small drops ("jumps") on the right. The thesis gives no
# dimensions; the ones chosen are listed in chiron-sim-hal's `scenario::lab_course_boxes`
# (bump 0.12 m, ramp 10° to 0.10 m bricks 0.20 m long with 0.08 m gaps, drops at x = 4.35 m
# and 4.8 m). Drive +x at up to 0.5 m/s (§6.1).
terrain:
  kind: lab_course
