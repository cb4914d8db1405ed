bus: udp://127.0.0.1:1
joints:
  - { name: knee_pitch_1, node_id: 13, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: knee_pitch_1, node_id: 13, counts_per_rad: 100000, rated_torque_nm: 76 }
