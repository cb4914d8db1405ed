plugins:
  homing: {type: homing, autostart: true, params: {duration: 2.0}}
  impedance_control: {type: impedance_control, params: {stiffness: low}}
