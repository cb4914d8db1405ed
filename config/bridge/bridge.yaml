# chiron-bridge: Chiron on the network through Zenoh, ROS 2 (rmw_zenoh) compatible.
# See README "The robot on the network: Zenoh / ROS 2".
ros:
  domain_id: 0            # ROS_DOMAIN_ID
  namespace: /            # e.g. /robot1 for one robot of a fleet
  node_name: chiron_bridge
  base_frame: base_link   # frame_id of joint states, contact forces, diagnostics
  imu_frame: imu_link     # frame_id of the IMU message
zenoh:
  mode: client            # everything through the router (rmw_zenohd or `chiron-bridge router`)
  connect: [tcp/127.0.0.1:7447]
  listen: []
topics:                   # rate_hz: decimated publication rate (0 disables the topic)
  joint_states: {name: joint_states, rate_hz: 50}
  imu: {name: imu, rate_hz: 100}
  contact_force: {name: contact_force, rate_hz: 20}   # contact_force/leg1 .. leg4
  diagnostics: {name: diagnostics, rate_hz: 1}
commands:
  enabled: false          # remote commands (cmd_vel, queryables) are off unless set true
  cmd_vel_topic: cmd_vel
  deadman_s: 0.5          # no Twist for this long: drive command back to 0
  max_rate_hz: 50         # requests per second into chirond, at most
  max_linear_mps: 0.5     # |vx|, |vy| clamp
  max_angular_rps: 0.5    # |wz| clamp
  request_timeout_s: 2.0
