# Chiron CAN HAL: CANopen CiA 402 drives of CENTAURO (chiron-can-hal, chiron-virtual-drives).
#
# buses: one bus thread and one SYNC each, gathered into one state. interface = a SocketCAN
#      interface (can0) or the UDP frame bus on loopback (udp://127.0.0.1:PORT); `--bus` on the
#      command line overrides them (one value per bus, in order, or NAME=INTERFACE). Both
#      binaries take the same values. On the robot: can0..can9 at 1 Mbit/s.
# Units: counts_per_rad = encoder counts per joint radian (after the gearbox);
#        rated_torque_nm = joint torque, N·m, that 1000 drive units stand for (CiA 402 torques are
#        in per mille of rated torque); direction = ±1 between drive and URDF axis; offset_rad = joint
#        position at 0 counts. Limits (position_min/max, velocity_max, effort_max) default to the
#        robot URDF's and may be overridden per joint.
# Node ids: torso 1, leg i joints 10i+1..10i+6 (hip yaw, hip pitch, knee, ankle pitch, ankle yaw,
#        wheel), arm 1 51..56, arm 2 61..66, IMU 100, master 127.
# Bus load (checked at start, see hal/can/src/bandwidth.rs; classic 11-bit frames, worst-case
#        stuffing): torque mode puts per drive a 4-byte RxPDO (95 bits) and TxPDOs of 8 and 7
#        bytes (135 + 125 bits) on the bus each cycle, 355 bit times; with SYNC, heartbeats and
#        one reserve frame a 1 Mbit/s bus carries 4 drives in 2 ms (1622 of 2000 bits, 81 %).
#        Hence 10 buses: 4 leg buses (hip yaw, hip pitch, knee, ankle pitch), 2 for the ankle
#        yaw + wheel drives of two legs each, 2 arm buses (joints 1-4), 1 for the four wrist
#        joints, and the torso drive with the IMU. The old one-bus mapping (37 drives, 149 frames
#        per cycle) is refused with its figures.
buses:
  - { name: torso, interface: "udp://127.0.0.1:17400", bitrate: 1000000 }
  - { name: leg1, interface: "udp://127.0.0.1:17401", bitrate: 1000000 }
  - { name: leg2, interface: "udp://127.0.0.1:17402", bitrate: 1000000 }
  - { name: leg3, interface: "udp://127.0.0.1:17403", bitrate: 1000000 }
  - { name: leg4, interface: "udp://127.0.0.1:17404", bitrate: 1000000 }
  - { name: feet12, interface: "udp://127.0.0.1:17405", bitrate: 1000000 }
  - { name: feet34, interface: "udp://127.0.0.1:17406", bitrate: 1000000 }
  - { name: arm1, interface: "udp://127.0.0.1:17407", bitrate: 1000000 }
  - { name: arm2, interface: "udp://127.0.0.1:17408", bitrate: 1000000 }
  - { name: wrists, interface: "udp://127.0.0.1:17409", bitrate: 1000000 }
mode: torque                    # torque (CST, 10) | position (CSP, 8) | velocity (CSV, 9)
missed_cycles_limit: 5          # K: cycles without a drive's TxPDOs → drive lost, HAL safe
stale_cycles: 3                 # feedback older than this many HAL cycles → joint STALE, HAL safe
gather_deadline_us: 1500        # TxPDOs must arrive within this time after SYNC
max_bus_load: 0.9               # worst-case share of the period a bus may carry
bus_fifo_priority: 80           # SCHED_FIFO priority of the bus threads (0: normal scheduling)
state_transition_timeout_ms: 2000
mode_switch_timeout_ms: 2000
sdo_timeout_ms: 50
sdo_retries: 3
heartbeat_producer_ms: 100      # each drive's heartbeat (0x1017)
heartbeat_timeout_ms: 350       # HAL side: no drive heartbeat for this long → drive lost
# Drive-side watchdogs, written at start-up over SDO and read back:
master_node_id: 127             # the master's heartbeat is COB-ID 0x700 + 127
master_heartbeat_ms: 20         # the master's heartbeat period
drive_heartbeat_consumer_ms: 60 # 0x1016: a drive that misses the master's heartbeat this long
abort_connection_option: 3      # ... runs 0x6007: 3 = quick stop
quick_stop_option: 2            # 0x605A: quick-stop ramp, then switch on disabled
sync_window_us: 1500            # 0x1007 (0x1006 is the HAL period)
reconnect_backoff_min_ms: 10
reconnect_backoff_max_ms: 1000
fault_reset: manual             # manual | auto
auto_fault_reset_delay_ms: 500
imu: { bus: torso, node_id: 100, quaternion_lsb: 3.0518509475997192e-05, gyro_lsb_rad_s: 0.001, accel_lsb_m_s2: 0.001 }
joints:
  - { name: torso_yaw, node_id: 1, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: torso }
  - { name: hip_yaw_1, node_id: 11, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg1 }
  - { name: hip_pitch_1, node_id: 12, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg1 }
  - { name: knee_pitch_1, node_id: 13, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg1 }
  - { name: ankle_pitch_1, node_id: 14, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: leg1 }
  - { name: ankle_yaw_1, node_id: 15, counts_per_rad: 100000, rated_torque_nm: 8.75, bus: feet12 }
  - { name: j_wheel_1, node_id: 16, counts_per_rad: 100000, rated_torque_nm: 8.75, bus: feet12 }
  - { name: hip_yaw_2, node_id: 21, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg2 }
  - { name: hip_pitch_2, node_id: 22, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg2 }
  - { name: knee_pitch_2, node_id: 23, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg2 }
  - { name: ankle_pitch_2, node_id: 24, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: leg2 }
  - { name: ankle_yaw_2, node_id: 25, counts_per_rad: 100000, rated_torque_nm: 8.75, bus: feet12 }
  - { name: j_wheel_2, node_id: 26, counts_per_rad: 100000, rated_torque_nm: 8.75, bus: feet12 }
  - { name: hip_yaw_3, node_id: 31, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg3 }
  - { name: hip_pitch_3, node_id: 32, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg3 }
  - { name: knee_pitch_3, node_id: 33, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg3 }
  - { name: ankle_pitch_3, node_id: 34, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: leg3 }
  - { name: ankle_yaw_3, node_id: 35, counts_per_rad: 100000, rated_torque_nm: 8.75, bus: feet34 }
  - { name: j_wheel_3, node_id: 36, counts_per_rad: 100000, rated_torque_nm: 8.75, bus: feet34 }
  - { name: hip_yaw_4, node_id: 41, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg4 }
  - { name: hip_pitch_4, node_id: 42, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg4 }
  - { name: knee_pitch_4, node_id: 43, counts_per_rad: 100000, rated_torque_nm: 76, bus: leg4 }
  - { name: ankle_pitch_4, node_id: 44, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: leg4 }
  - { name: ankle_yaw_4, node_id: 45, counts_per_rad: 100000, rated_torque_nm: 8.75, bus: feet34 }
  - { name: j_wheel_4, node_id: 46, counts_per_rad: 100000, rated_torque_nm: 8.75, bus: feet34 }
  - { name: j_arm1_1, node_id: 51, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: arm1 }
  - { name: j_arm1_2, node_id: 52, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: arm1 }
  - { name: j_arm1_3, node_id: 53, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: arm1 }
  - { name: j_arm1_4, node_id: 54, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: arm1 }
  - { name: j_arm1_5, node_id: 55, counts_per_rad: 100000, rated_torque_nm: 13.75, bus: wrists }
  - { name: j_arm1_6, node_id: 56, counts_per_rad: 100000, rated_torque_nm: 13.75, bus: wrists }
  - { name: j_arm2_1, node_id: 61, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: arm2 }
  - { name: j_arm2_2, node_id: 62, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: arm2 }
  - { name: j_arm2_3, node_id: 63, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: arm2 }
  - { name: j_arm2_4, node_id: 64, counts_per_rad: 100000, rated_torque_nm: 36.75, bus: arm2 }
  - { name: j_arm2_5, node_id: 65, counts_per_rad: 100000, rated_torque_nm: 13.75, bus: wrists }
  - { name: j_arm2_6, node_id: 66, counts_per_rad: 100000, rated_torque_nm: 13.75, bus: wrists }
