terrain:
  kind: rough
  count: 5
  area: [10.0, 4.0]
  x_start: 1.0
  half_size: [0.3, 0.05]
  max_protrusion: 0.124
  max_tilt: 0.4
