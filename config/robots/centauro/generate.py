#!/usr/bin/env python3
"""Generate Chiron's own CENTAURO-like robot description (``centauro.urdf``).

Run ``python3 generate.py`` in this folder; it rewrites ``centauro.urdf`` beside it.
Standard library only.

The robot is written for this project from the parameter table below.  Joint and link
names follow the real CENTAURO (IIT) so that the thesis's configuration files apply
unchanged (``base_link``, ``contact_1..4``, the ``motor_pd`` globs).  The figures of the
legs, pelvis, torso and arms (joint origins, axes, masses, centres of mass, inertias,
effort / velocity / position limits) are taken from the published CENTAURO description;
the neck and head cameras are not modelled as joints: their mass is lumped into a fixed
``head`` body on the torso, and the pelvis camera is a fixed ``camera_link`` body, so the
total mass (117.118 kg) and the forward centre of mass match the robot.

Structure (as the real robot):

    world --reference (floating)--> base_link --base_joint (fixed)--> pelvis
    pelvis --imu_joint (fixed)--> imu_link
    pelvis --hip_yaw_i--> hip1_i --hip_pitch_i--> hip2_i --knee_pitch_i--> knee_i
           --ankle_pitch_i--> ankle1_i --ankle_yaw_i--> ankle2_i --j_wheel_i--> wheel_i
    ankle2_i --contact_joint_i (fixed)--> contact_i   (bottom of the wheel, r = 0.124 m)
    pelvis --torso_yaw--> torso_2 --j_arm{1,2}_1..6--> arm{1,2}_1..6 --> ball{1,2} --> ball{1,2}_tip

Legs: 1 front-left, 2 front-right, 3 rear-left, 4 rear-right.  Right legs and the right
arm are mirror images of the left ones across the sagittal plane.  A mirrored leg joint
uses the mirrored axis, so the mirrored posture is q_right = -q_left (the convention of the
real robot's homing posture); arm joints keep the left axis, like the real robot.

Geometry is primitive only (no meshes): a box on the pelvis and on the torso and a
cylinder on each wheel, as collision and visual shapes, so a simulator can use them.

Units: metres, radians, kilograms, kg·m², N·m, rad/s.
"""

import math
import os

# ---------------------------------------------------------------------------------------
# Parameter table
# ---------------------------------------------------------------------------------------

ROBOT_NAME = "centauro"
WHEEL_RADIUS = 0.124  # m
WHEEL_WIDTH = 0.08  # m, collision cylinder length

# Inertial entries: (mass kg, com xyz m, (ixx, ixy, ixz, iyy, iyz, izz) kg·m² about the com,
# axes of the link frame).

PELVIS = dict(
    mass=26.584529,
    com=(-0.0016320207, 0.0026534004, 0.079167428),
    inertia=(0.39195477, 0.024781259, 0.017108607, 1.0000709, 0.0052627106, 1.0679989),
    # collision / visual box: size xyz and centre in the pelvis frame
    box_size=(0.62, 0.36, 0.22),
    box_center=(0.0, 0.0, 0.06),
)

IMU_ORIGIN = (0.248316, 0.0, 0.015)  # pelvis frame

# Pelvis camera (a fixed body: the real robot's D435i on the front of the pelvis).
CAMERA = dict(
    origin=(0.29947, 0.0, 0.02673),  # pelvis frame
    rpy=(0.0, 0.545, -0.008),
    mass=0.564,
    com=(0.0, 0.0, 0.0),
    inertia=(0.003881243, 0.0, 0.0, 0.00049894, 0.0, 0.003879257),
)

TORSO_YAW = dict(
    origin=(0.2, 0.0, 0.256),  # pelvis frame
    axis=(0.0, 0.0, 1.0),
    limits=(-2.618, 2.618),
    effort=147.0,
    velocity=5.7,
)

TORSO = dict(
    mass=12.553731,
    com=(-0.019497794, 0.0045317835, 0.13768283),
    inertia=(0.063643392, 8.939e-05, -0.00086873, 0.02680235, -4.657e-05, 0.04743015),
    box_size=(0.22, 0.36, 0.30),
    box_center=(-0.02, 0.0, 0.14),
)

# Head: the neck base, the two neck motors and the head camera of the real robot, lumped
# into one fixed body on torso_2 (parts: mass, position in torso_2, inertia about own com).
HEAD_ORIGIN = (0.0030637045, 0.0061607221, 0.158)  # torso_2 frame
_NECK_MOTOR_I = (0.0003718568, -9.42983e-05, -2.80644e-05, 0.0001886879, -1.54534e-05, 0.0005023443)
HEAD_PARTS = [
    (0.33878686, (0.0, 0.0, 0.0), _NECK_MOTOR_I),  # neck base
    (0.33878686, (0.0822724, 0.0, 0.242), _NECK_MOTOR_I),  # lidar motor
    (0.33878686, (0.06, 0.0, 0.1375), _NECK_MOTOR_I),  # head camera motor
    (0.564, (0.09015, 0.0175, 0.1375), (0.003881243, 0.0, 0.0, 0.00049894, 0.0, 0.003879257)),  # camera
]

# Legs: hip positions on the pelvis (x sign f, y sign s) and the left leg's chain.
HIP_X = 0.25
HIP_Y = 0.125
HIP_Z = -0.0566
LEGS = {1: (+1, +1), 2: (+1, -1), 3: (-1, +1), 4: (-1, -1)}  # leg -> (f, s)

# The left leg's chain.  For each joint: name prefix, child link prefix, origin xyz and rpy
# in the parent link frame, axis in the child frame, position limits, effort, velocity,
# and the child link's mirror axis (0 x, 1 y, 2 z: the link-frame axis that flips for the
# right legs).  The first joint's parent is the pelvis (mirror axis y).
LEG_CHAIN = [
    dict(joint="hip_yaw", link="hip1", xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0),
         axis=(0, 0, -1), limits=(-2.03, 2.51), effort=304.0, velocity=8.8, mirror=1,
         mass=2.3349153, com=(0.0003595855, 0.033338818, -0.059190309),
         inertia=(0.0068405374, 1.8572633e-05, -4.8325972e-05, 0.0026261815, 0.0001564273, 0.0066933354)),
    dict(joint="hip_pitch", link="hip2", xyz=(0.0, 0.1146, -0.0625), rpy=(math.pi / 2, 0.0, 0.0),
         axis=(0, 0, -1), limits=(-2.02, 2.02), effort=304.0, velocity=8.8, mirror=2,
         mass=3.4572118, com=(-4.6285952e-06, -0.2214019, 0.03316685),
         inertia=(0.050469853, -7.7849387e-06, -9.220581e-06, 0.008181597, 0.0059796848, 0.048213809)),
    dict(joint="knee_pitch", link="knee", xyz=(0.0, -0.3, 0.1182), rpy=(math.pi, 0.0, 0.0),
         axis=(0, 0, -1), limits=(-2.40, 2.40), effort=304.0, velocity=8.8, mirror=2,
         mass=2.1199315, com=(0.00012063381, 0.14620674, 0.029740711),
         inertia=(0.018426403, 2.8226636e-05, -2.9204348e-05, 0.0047685615, -0.002640771, 0.017793722)),
    dict(joint="ankle_pitch", link="ankle1", xyz=(0.0, 0.2, 0.10015), rpy=(math.pi, 0.0, 0.0),
         axis=(0, 0, -1), limits=(-2.40, 2.32), effort=147.0, velocity=8.1, mirror=2,
         mass=1.4023368, com=(0.00012360094, -0.06274712, -0.0049068453),
         inertia=(0.0049928829, 5.7623557e-06, 1.9606394e-05, 0.0017621464, 0.00045315091, 0.0048706328)),
    dict(joint="ankle_yaw", link="ankle2", xyz=(0.0, -0.139, -0.00085), rpy=(-math.pi / 2, 0.0, 0.0),
         axis=(0, 0, -1), limits=(-2.55, 2.54), effort=35.0, velocity=20.0, mirror=1,
         mass=2.440929, com=(0.00018512273, 0.0017369405, -0.091340683),
         inertia=(0.017711499, 1.0713141e-05, -2.2094697e-05, 0.014263485, 0.00033426702, 0.0080747557)),
]
WHEEL = dict(joint="j_wheel", link="wheel", xyz=(0.0, 0.0, -0.14435), rpy=(math.pi / 2, 0.0, 0.0),
             axis=(0, 0, -1), limits=None, effort=35.0, velocity=20.0, mirror=2,
             mass=1.8569388, com=(0.0, 0.0, 0.00015403767),
             inertia=(0.0086373591, 0.0, 0.0, 0.0086373644, 0.0, 0.016376551))
# The contact frame: the bottom of the wheel, in the ankle2 frame (wheel centre - radius).
CONTACT_Z = WHEEL["xyz"][2] - WHEEL_RADIUS

# Arms: the left arm (arm 1); arm 2 mirrors it across the sagittal plane (link mirror axis
# y), keeping each joint's axis as the real robot does.
ARM_CHAIN = [
    dict(xyz=(0.0457475, 0.169137, 0.116626), rpy=(0.174533, 0.0, -0.5235988), axis=(0, 1, 0),
         limits=(-3.312, 1.615), effort=147.0, velocity=3.86,
         mass=1.9628675, com=(-0.0074457212, 0.03410796, 0.00010978102),
         inertia=(0.0053547717, 0.00036428926, 1.5089568e-05, 0.0033923328, 5.5692312e-05, 0.0068921413)),
    dict(xyz=(-0.09015, 0.062, 0.0), rpy=(-0.1745327, 0.0, 0.0), axis=(1, 0, 0),
         limits=(0.02, 3.431), effort=147.0, velocity=3.86,
         mass=1.8595811, com=(0.058142302, 5.7450803e-05, -0.077477683),
         inertia=(0.013776643, 3.7788675e-05, 0.0037690171, 0.015677464, -9.4893549e-06, 0.0046317657)),
    dict(xyz=(0.09015, 0.0, -0.21815), rpy=(0.0, 0.0, 0.0), axis=(0, 0, 1),
         limits=(-2.552, 2.566), effort=147.0, velocity=6.06,
         mass=1.6678109, com=(0.014625194, 0.0008172672, -0.028333545),
         inertia=(0.0064480435, -0.00015639093, 0.0012205359, 0.0073372077, 8.9941532e-05, 0.0036738448)),
    dict(xyz=(0.045, 0.05515, -0.074), rpy=(0.0, 0.0, 0.0), axis=(0, 1, 0),
         limits=(-2.465, 0.28), effort=147.0, velocity=6.06,
         mass=1.3157289, com=(-0.0076833067, -0.040302205, -0.043492779),
         inertia=(0.004330394, -0.00011737391, -0.00041923199, 0.0038539919, -0.00079573038, 0.0017594689)),
    dict(xyz=(-0.015, -0.05515, -0.095), rpy=(0.0, 0.0, 0.0), axis=(0, 0, 1),
         limits=(-2.569, 2.562), effort=55.0, velocity=11.72,
         mass=1.4908547, com=(-0.00011079615, 0.011590836, -0.07816026),
         inertia=(0.0085692128, 1.7856252e-05, 1.9379365e-05, 0.0077454159, -0.00032860094, 0.0027441921)),
    dict(xyz=(0.0, 0.049, -0.156), rpy=(0.0, 0.0, 0.0), axis=(0, 1, 0),
         limits=(-1.529, 1.509), effort=55.0, velocity=11.72,
         mass=1.1263612, com=(-4.6502396e-06, -0.038014094, -0.069926878),
         inertia=(0.0051871784, 2.724437e-05, 2.2833496e-06, 0.0048037789, -0.00072165653, 0.0012771388)),
]
# The end-effector ball on arm*_6 and its tip frame.
BALL = dict(xyz=(0.0, -0.05, -0.105), mass=1.27, com=(-1.0072498e-05, 3.7590658e-05, 0.019772332),
            inertia=(0.0023061092, 2.9181758e-07, -2.1246684e-07, 0.0023053155, 7.9290978e-07, 0.0030675616))
BALL_TIP_Z = -0.07

# ---------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------


def fmt(x):
    """A float as the shortest text that reads back to the same double."""
    if x == 0.0:
        return "0"
    return repr(float(x))


def v3(v):
    return " ".join(fmt(x) for x in v)


def mirror_vec(v, axis):
    out = list(v)
    out[axis] = -out[axis]
    return tuple(out)


def mirror_inertia(inertia, axis):
    """Reflect an inertia tensor across the plane normal to a link-frame axis."""
    ixx, ixy, ixz, iyy, iyz, izz = inertia
    if axis == 0:
        return (ixx, -ixy, -ixz, iyy, iyz, izz)
    if axis == 1:
        return (ixx, -ixy, ixz, iyy, -iyz, izz)
    return (ixx, ixy, -ixz, iyy, -iyz, izz)


def lump(parts):
    """Mass, com and inertia about the com of rigidly joined parts (parallel-axis theorem)."""
    m = sum(p[0] for p in parts)
    c = tuple(sum(p[0] * p[1][k] for p in parts) / m for k in range(3))
    ixx = ixy = ixz = iyy = iyz = izz = 0.0
    for mass, pos, (a, b, cc, d, e, f) in parts:
        x, y, z = (pos[k] - c[k] for k in range(3))
        ixx += a + mass * (y * y + z * z)
        iyy += d + mass * (x * x + z * z)
        izz += f + mass * (x * x + y * y)
        ixy += b - mass * x * y
        ixz += cc - mass * x * z
        iyz += e - mass * y * z
    return m, c, (ixx, ixy, ixz, iyy, iyz, izz)


class Urdf:
    def __init__(self, name):
        self.lines = [
            '<?xml version="1.0"?>',
            "<!-- Generated by config/robots/centauro/generate.py: edit the table there, not this file. -->",
            f'<robot name="{name}">',
        ]

    def link(self, name, mass=None, com=None, inertia=None, shapes=()):
        if mass is None and not shapes:
            self.lines.append(f'  <link name="{name}"/>')
            return
        self.lines.append(f'  <link name="{name}">')
        if mass is not None:
            ixx, ixy, ixz, iyy, iyz, izz = inertia
            self.lines += [
                "    <inertial>",
                f'      <origin xyz="{v3(com)}" rpy="0 0 0"/>',
                f'      <mass value="{fmt(mass)}"/>',
                f'      <inertia ixx="{fmt(ixx)}" ixy="{fmt(ixy)}" ixz="{fmt(ixz)}" '
                f'iyy="{fmt(iyy)}" iyz="{fmt(iyz)}" izz="{fmt(izz)}"/>',
                "    </inertial>",
            ]
        for tag in ("visual", "collision"):
            for origin, geometry in shapes:
                self.lines += [
                    f"    <{tag}>",
                    f'      <origin xyz="{v3(origin)}" rpy="0 0 0"/>',
                    f"      <geometry>{geometry}</geometry>",
                    f"    </{tag}>",
                ]
        self.lines.append("  </link>")

    def joint(self, name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None,
              limits=None, effort=None, velocity=None):
        self.lines.append(f'  <joint name="{name}" type="{kind}">')
        self.lines.append(f'    <parent link="{parent}"/>')
        self.lines.append(f'    <child link="{child}"/>')
        if kind != "floating":
            self.lines.append(f'    <origin xyz="{v3(xyz)}" rpy="{v3(rpy)}"/>')
        if axis is not None:
            self.lines.append(f'    <axis xyz="{v3(axis)}"/>')
        if effort is not None:
            lim = f'effort="{fmt(effort)}" velocity="{fmt(velocity)}"'
            if limits is not None:
                lim = f'lower="{fmt(limits[0])}" upper="{fmt(limits[1])}" ' + lim
            self.lines.append(f"    <limit {lim}/>")
        self.lines.append("  </joint>")

    def text(self):
        return "\n".join(self.lines + ["</robot>", ""])


def box(size):
    return f'<box size="{v3(size)}"/>'


def build():
    u = Urdf(ROBOT_NAME)
    u.link("world")
    u.joint("reference", "floating", "world", "base_link")
    u.link("base_link")
    u.joint("base_joint", "fixed", "base_link", "pelvis")
    p = PELVIS
    u.link("pelvis", p["mass"], p["com"], p["inertia"], [(p["box_center"], box(p["box_size"]))])
    u.joint("imu_joint", "fixed", "pelvis", "imu_link", xyz=IMU_ORIGIN)
    u.link("imu_link")
    c = CAMERA
    u.joint("camera_joint", "fixed", "pelvis", "camera_link", xyz=c["origin"], rpy=c["rpy"])
    u.link("camera_link", c["mass"], c["com"], c["inertia"])

    # Torso, head and arms.
    t = TORSO_YAW
    u.joint("torso_yaw", "revolute", "pelvis", "torso_2", xyz=t["origin"], axis=t["axis"],
            limits=t["limits"], effort=t["effort"], velocity=t["velocity"])
    t = TORSO
    u.link("torso_2", t["mass"], t["com"], t["inertia"], [(t["box_center"], box(t["box_size"]))])
    hm, hc, hi = lump(HEAD_PARTS)
    u.joint("head_joint", "fixed", "torso_2", "head", xyz=HEAD_ORIGIN)
    u.link("head", hm, hc, hi)
    for arm, s in ((1, +1), (2, -1)):
        parent = "torso_2"
        for k, j in enumerate(ARM_CHAIN, start=1):
            child = f"arm{arm}_{k}"
            xyz, rpy, lim = j["xyz"], j["rpy"], j["limits"]
            com, inertia = j["com"], j["inertia"]
            if s < 0:
                xyz = mirror_vec(xyz, 1)
                rpy = (-rpy[0], rpy[1], -rpy[2])
                com = mirror_vec(com, 1)
                inertia = mirror_inertia(inertia, 1)
                # The axis is kept; the mirrored motion is q' = q for an axis normal to the
                # sagittal plane and q' = -q for one inside it.
                if j["axis"][1] == 0:
                    lim = (-lim[1], -lim[0])
            u.joint(f"j_arm{arm}_{k}", "revolute", parent, child, xyz=xyz, rpy=rpy,
                    axis=j["axis"], limits=lim, effort=j["effort"], velocity=j["velocity"])
            u.link(child, j["mass"], com, inertia)
            parent = child
        b = BALL
        u.joint(f"j_arm{arm}_8", "fixed", parent, f"ball{arm}", xyz=mirror_vec(b["xyz"], 1) if s < 0 else b["xyz"])
        u.link(f"ball{arm}", b["mass"], b["com"], b["inertia"])
        u.joint(f"j_ball{arm}_tip", "fixed", f"ball{arm}", f"ball{arm}_tip", xyz=(0, 0, BALL_TIP_Z))
        u.link(f"ball{arm}_tip")

    # Legs.
    for leg, (f, s) in LEGS.items():
        parent = "pelvis"
        parent_mirror = 1
        for k, j in enumerate(LEG_CHAIN + [WHEEL]):
            child = f"{j['link']}_{leg}"
            xyz = (f * HIP_X, s * HIP_Y, HIP_Z) if k == 0 else j["xyz"]
            axis, lim, com, inertia = j["axis"], j["limits"], j["com"], j["inertia"]
            mirrored = s < 0
            if mirrored:
                if k > 0:
                    xyz = mirror_vec(xyz, parent_mirror)
                axis = mirror_vec(axis, j["mirror"])
                com = mirror_vec(com, j["mirror"])
                inertia = mirror_inertia(inertia, j["mirror"])
            # Position limits follow the mirrored motion q' = -q: the hip yaw of a rear leg
            # is mirrored front/back as well (it points backwards), the other joints by side.
            flip = (f * s < 0) if j["joint"] == "hip_yaw" else mirrored
            if lim is not None and flip:
                lim = (-lim[1], -lim[0])
            kind = "continuous" if lim is None else "revolute"
            u.joint(f"{j['joint']}_{leg}", kind, parent, child, xyz=xyz, rpy=j["rpy"], axis=axis,
                    limits=lim, effort=j["effort"], velocity=j["velocity"])
            shapes = []
            if j is WHEEL:
                shapes = [((0, 0, 0), f'<cylinder radius="{fmt(WHEEL_RADIUS)}" length="{fmt(WHEEL_WIDTH)}"/>')]
            u.link(child, j["mass"], com, inertia, shapes)
            if j["link"] == "ankle2":
                ankle = child
            parent = child
            parent_mirror = j["mirror"]
        u.joint(f"contact_joint_{leg}", "fixed", ankle, f"contact_{leg}", xyz=(0, 0, CONTACT_Z))
        u.link(f"contact_{leg}")
    return u.text()


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    path = os.path.join(here, "centauro.urdf")
    text = build()
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
