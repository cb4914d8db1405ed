terrain:
  kind: rough
  count: 3
  area: [1e308, -4.0]
  x_start: .nan
  half_size: [0.3, 0.05]
  max_protrusion: -1
  max_tilt: 1e300
