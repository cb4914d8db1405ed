# Chiron CAN HAL: CANopen CiA 402 drives of CENTAURO (chiron-can-hal, chiron-virtual-drives).
#
# bus: a SocketCAN interface (can0) or the UDP frame bus on loopback (udp://127.0.0.1:PORT);
#      `--bus` on the command line overrides it. Both binaries take the same value.
# Units: counts_per_rad = encoder counts per joint radian (after the gearbox);
#        rated_torque_nm = joint torque, N·m, that 1000 drive units stand for (CiA 402 torques are
#        in per mille of rated torque); direction = ±1 between drive and URDF axis; offset_rad = joint
#        position at 0 counts. Limits (position_min/max, velocity_max, effort_max) default to the
#        robot URDF's and may be overridden per joint.
# Node ids: torso 1, leg i joints 10i+1..10i+6 (hip yaw, hip pitch, knee, ankle pitch, ankle yaw,
#        wheel), arm 1 51..56, arm 2 61..66.
# Bus load: 37 drives × 4 PDOs + SYNC per cycle is 149 frames, far more than one 1 Mbit/s CAN bus
#        carries in 2 ms (~8 frames of 8 bytes per ms, so ~16 per cycle); on hardware split the
#        drives over several buses (one HAL per bus, 3–4 drives each) or lengthen the period.
#        The UDP bus has no such limit.
bus: udp://127.0.0.1:17400
mode: torque                    # torque (CST, 10) | position (CSP, 8) | velocity (CSV, 9)
missed_cycles_limit: 5          # K: cycles without a drive's TxPDOs → drive lost, HAL safe
gather_deadline_us: 1000        # TxPDOs must arrive within this time after SYNC
state_transition_timeout_ms: 2000
mode_switch_timeout_ms: 2000
sdo_timeout_ms: 50
sdo_retries: 3
heartbeat_producer_ms: 100
heartbeat_timeout_ms: 350
reconnect_backoff_min_ms: 10
reconnect_backoff_max_ms: 1000
fault_reset: manual             # manual | auto
auto_fault_reset_delay_ms: 500
joints:
  - { name: torso_yaw, node_id: 1, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: hip_yaw_1, node_id: 11, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: hip_pitch_1, node_id: 12, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: knee_pitch_1, node_id: 13, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: ankle_pitch_1, node_id: 14, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: ankle_yaw_1, node_id: 15, counts_per_rad: 100000, rated_torque_nm: 8.75 }
  - { name: j_wheel_1, node_id: 16, counts_per_rad: 100000, rated_torque_nm: 8.75 }
  - { name: hip_yaw_2, node_id: 21, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: hip_pitch_2, node_id: 22, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: knee_pitch_2, node_id: 23, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: ankle_pitch_2, node_id: 24, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: ankle_yaw_2, node_id: 25, counts_per_rad: 100000, rated_torque_nm: 8.75 }
  - { name: j_wheel_2, node_id: 26, counts_per_rad: 100000, rated_torque_nm: 8.75 }
  - { name: hip_yaw_3, node_id: 31, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: hip_pitch_3, node_id: 32, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: knee_pitch_3, node_id: 33, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: ankle_pitch_3, node_id: 34, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: ankle_yaw_3, node_id: 35, counts_per_rad: 100000, rated_torque_nm: 8.75 }
  - { name: j_wheel_3, node_id: 36, counts_per_rad: 100000, rated_torque_nm: 8.75 }
  - { name: hip_yaw_4, node_id: 41, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: hip_pitch_4, node_id: 42, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: knee_pitch_4, node_id: 43, counts_per_rad: 100000, rated_torque_nm: 76 }
  - { name: ankle_pitch_4, node_id: 44, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: ankle_yaw_4, node_id: 45, counts_per_rad: 100000, rated_torque_nm: 8.75 }
  - { name: j_wheel_4, node_id: 46, counts_per_rad: 100000, rated_torque_nm: 8.75 }
  - { name: j_arm1_1, node_id: 51, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: j_arm1_2, node_id: 52, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: j_arm1_3, node_id: 53, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: j_arm1_4, node_id: 54, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: j_arm1_5, node_id: 55, counts_per_rad: 100000, rated_torque_nm: 13.75 }
  - { name: j_arm1_6, node_id: 56, counts_per_rad: 100000, rated_torque_nm: 13.75 }
  - { name: j_arm2_1, node_id: 61, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: j_arm2_2, node_id: 62, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: j_arm2_3, node_id: 63, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: j_arm2_4, node_id: 64, counts_per_rad: 100000, rated_torque_nm: 36.75 }
  - { name: j_arm2_5, node_id: 65, counts_per_rad: 100000, rated_torque_nm: 13.75 }
  - { name: j_arm2_6, node_id: 66, counts_per_rad: 100000, rated_torque_nm: 13.75 }
