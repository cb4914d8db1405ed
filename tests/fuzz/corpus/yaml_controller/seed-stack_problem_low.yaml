# Chiron stack of tasks for CENTAURO, low stiffness (thesis Table 4.1).
# Same schema as the thesis's stack_problem.yaml (appendix A.4): one Cartesian impedance
# task per leg, base_link -> contact_i. stiffness: [x, y, z] N/m, [roll, pitch, yaw] N*m/rad,
# base_link frame; damping: damping ratio per direction (unitless).

stack:
    - ["Leg1", "Leg2", "Leg3", "Leg4"]

constraints: ["JointLimits", "VelocityLimits"]

Leg1:
    type: "Interaction"
    name: leg_1
    active: true
    distal_link: contact_1
    base_link: base_link
    orientation_gain: 2.0
    stiffness: [10000.0, 10000.0, 500.0, 2000.0, 2000.0, 2000.0]
    damping: [0.7, 0.7, 0.7, 0.7, 0.7, 0.7]

Leg2:
    type: "Interaction"
    name: leg_2
    active: true
    distal_link: contact_2
    base_link: base_link
    orientation_gain: 2.0
    stiffness: [10000.0, 10000.0, 500.0, 2000.0, 2000.0, 2000.0]
    damping: [0.7, 0.7, 0.7, 0.7, 0.7, 0.7]

Leg3:
    type: "Interaction"
    name: leg_3
    active: true
    distal_link: contact_3
    base_link: base_link
    orientation_gain: 2.0
    stiffness: [10000.0, 10000.0, 500.0, 2000.0, 2000.0, 2000.0]
    damping: [0.7, 0.7, 0.7, 0.7, 0.7, 0.7]

Leg4:
    type: "Interaction"
    name: leg_4
    active: true
    distal_link: contact_4
    base_link: base_link
    orientation_gain: 2.0
    stiffness: [10000.0, 10000.0, 500.0, 2000.0, 2000.0, 2000.0]
    damping: [0.7, 0.7, 0.7, 0.7, 0.7, 0.7]

JointLimits:
    type: "JointLimits"

VelocityLimits:
    type: "VelocityLimits"
