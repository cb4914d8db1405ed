# Thesis §5.4.1: the left side (+y legs) of the robot on a 0.125 m platform (roll step).
terrain:
  kind: step
  axis: roll
  height: 0.125
