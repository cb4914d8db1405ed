# Chiron attitude (roll/pitch) controller for CENTAURO, eq. 5.1-5.7 of the thesis.
# Same schema as the thesis's roll_pitch_controller_config.yaml (appendix A.5):
#   gain: K_p (1/s^2); damping_factor: zeta (K_v = 2 zeta sqrt(K_p)); relative_leg: the
#   contact frame paired with this leg across the roll / pitch axis (lever arm d, eq. 5.3);
#   Safety_limit.max_angle: largest |roll| or |pitch| in degrees before the controller trips;
#   Safety_limit.max_control_action: largest |commanded angular acceleration| (rad/s^2);
#   SettlingTime: expected 1% settling time (s), informational (eq. 5.7: 4.6/(zeta sqrt(K_p)) = 7.3 s).
# Gains are the thesis's most stable setting (section 5.4.2): K_p = 0.8, zeta = 0.7 on both axes.

Leg1:
  Roll:
    gain: 0.8
    relative_leg: contact_2
    damping_factor: 0.7
  Pitch:
    gain: 0.8
    relative_leg: contact_3
    damping_factor: 0.7
  Safety_limit:
    max_angle: 20 # deg
    max_control_action: 4.0
  SettlingTime: 10

Leg2:
  Roll:
    gain: 0.8
    relative_leg: contact_1
    damping_factor: 0.7
  Pitch:
    gain: 0.8
    relative_leg: contact_4
    damping_factor: 0.7
  Safety_limit:
    max_angle: 20 # deg
    max_control_action: 4.0
  SettlingTime: 10

Leg3:
  Roll:
    gain: 0.8
    relative_leg: contact_4
    damping_factor: 0.7
  Pitch:
    gain: 0.8
    relative_leg: contact_1
    damping_factor: 0.7
  Safety_limit:
    max_angle: 20 # deg
    max_control_action: 4.0
  SettlingTime: 10

Leg4:
  Roll:
    gain: 0.8
    relative_leg: contact_3
    damping_factor: 0.7
  Pitch:
    gain: 0.8
    relative_leg: contact_2
    damping_factor: 0.7
  Safety_limit:
    max_angle: 20 # deg
    max_control_action: 4.0
  SettlingTime: 10
