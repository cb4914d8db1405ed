bus: udp://127.0.0.1:1
joints:
  - { name: knee_pitch_1, node_id: 255, counts_per_rad: 1e308, rated_torque_nm: 1e-308 }
