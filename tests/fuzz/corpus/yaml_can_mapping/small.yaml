bus: udp://127.0.0.1:1
joints:
  - { name: knee_pitch_1, node_id: 13, counts_per_rad: 0, rated_torque_nm: 76 }
