# Thesis §5.4.1: the front (+x legs) of the robot on a 0.125 m platform (pitch step).
terrain:
  kind: step
  axis: pitch
  height: 0.125
