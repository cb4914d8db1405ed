# Chiron active-suspension controller (the thesis's `impedance_control` plugin params, A.3).
# Paths are relative to this file. Swap stack_path for stack_problem_low.yaml / _high.yaml to
# get the thesis's Tables 4.1 / 4.3; the thesis's own files can be given instead, unchanged.
stack_path: stack_problem_medium.yaml
attitude_path: attitude.yaml
# the thesis's stab_control_enable
attitude_enable: false
# control period, s (the HAL's bus cycle)
period: 0.002
# eq. 3.24: f(x) = (x + offset) / (rho + x^2)
regularisation: {offset: 0.01, rho: 0.001}
# first-order filter rates (1/s) for stiffness/damping and for leg-reference changes
gain_filter_rate: 5.0
reference_filter_rate: 10.0
# (the torque rate limit is chirond's: `safety.torque_rate` in N*m/s, applied to its final
# command from the torque the HAL reports as applied, for every plugin and the daemon hold)
# joint impedance for joints no leg task owns (upper body held at its homing posture):
# name or glob -> [kp N*m/rad, kd N*m*s/rad], first match wins, exact names before patterns
joint_gains:
  torso_yaw: [1000, 30]
  j_arm*_1: [500, 10]
  j_arm*_2: [500, 10]
  j_arm*_3: [500, 10]
  j_arm*_4: [500, 10]
  j_arm*_5: [100, 5]
  j_arm*_6: [100, 5]
  j_arm*_7: [100, 5]
  neck_pitch: [10, 1]
  neck_yaw: [10, 1]
  ankle_yaw_*: [300, 10]
  j_wheel_*: [0, 30]
  "*": [100, 5]
# wheel and steering controller (the thesis's omnisteering plugin)
omnisteering:
  max_linear_acc: 0.5     # m/s^2
  max_angular_acc: 0.5    # rad/s^2
  max_steering_speed: 3.0 # rad/s
  # Heading hold (not in the thesis: there a human on a joystick corrected the heading).
  # While no yaw rate is commanded, the drive holds the measured yaw with
  # wz += gain * (yaw_ref - yaw), at most heading_hold_max_rate. 0 = off (open-loop command).
  heading_hold_gain: 0.0      # 1/s
  heading_hold_max_rate: 0.5  # rad/s
  wheels:
    - {wheel_joint: j_wheel_1, steering_joint: ankle_yaw_1, contact_frame: contact_1, radius: 0.124}
    - {wheel_joint: j_wheel_2, steering_joint: ankle_yaw_2, contact_frame: contact_2, radius: 0.124}
    - {wheel_joint: j_wheel_3, steering_joint: ankle_yaw_3, contact_frame: contact_3, radius: 0.124}
    - {wheel_joint: j_wheel_4, steering_joint: ankle_yaw_4, contact_frame: contact_4, radius: 0.124}
