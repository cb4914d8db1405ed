#!/usr/bin/env python3
"""Reference data from Pinocchio for chiron-model's agreement test.

Usage (from the repository root, with Pinocchio installed: `pip install pin numpy`):

    python3 daemon/model/tools/pinocchio_fixture.py            # writes the fixtures
    python3 daemon/model/tools/pinocchio_fixture.py --bench    # also times computeAllTerms

For each robot it evaluates, at the homing posture and at a few random states, the
quantities chiron-model computes (M, h, g, RNEA torques for a random acceleration, centre
of mass and its Jacobian, kinetic energy, and per frame the world pose, the world-aligned
Jacobian, twist and classical J̇q̇) and writes them as JSON under
daemon/model/tests/fixtures/. Pinocchio is used only to make this test data.

States use chiron's conventions (the `chirond model inspect` state format): the base
quaternion is x, y, z, w; the base twist is in the base frame (Pinocchio's free-flyer
convention); one coordinate per joint (Pinocchio's continuous joints take cos, sin).
Matrices are written in Pinocchio's velocity order, named by `v_names`; the test maps the
names to chiron's order.
"""

import argparse
import json
import math
import os
import re
import sys
import time

import numpy as np
import pinocchio as pin

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", "..", ".."))
FIXTURES = os.path.join(HERE, "..", "tests", "fixtures")

BASE_V_NAMES = ["base_vx", "base_vy", "base_vz", "base_wx", "base_wy", "base_wz"]


def find_shared():
    d = ROOT
    while True:
        p = os.path.join(d, "shared")
        if os.path.isdir(p):
            return p
        nd = os.path.dirname(d)
        if nd == d:
            return None
        d = nd


def read_q_init(yaml_path):
    """The `q_init:` block of a robot yaml (flat `name: value` lines; stdlib only)."""
    out = {}
    inside = False
    for line in open(yaml_path, encoding="utf-8"):
        if re.match(r"^q_init:\s*$", line):
            inside = True
            continue
        if inside:
            m = re.match(r"^\s+([A-Za-z0-9_]+):\s*([-+0-9.eE]+)\s*$", line)
            if m:
                out[m.group(1)] = float(m.group(2))
            elif line.strip() and not line.startswith(" "):
                break
    return out


class Robot:
    def __init__(self, urdf):
        self.model = pin.buildModelFromUrdf(urdf)
        self.data = self.model.createData()
        m = self.model
        assert m.joints[1].shortname() == "JointModelFreeFlyer", "expects a world→base floating joint"
        self.v_names = [None] * m.nv
        self.v_names[0:6] = BASE_V_NAMES
        self.joints = []  # (name, idx_q, nq, idx_v, lower, upper)
        for jid in range(2, m.njoints):
            j = m.joints[jid]
            name = m.names[jid]
            self.v_names[j.idx_v] = name
            lo = m.lowerPositionLimit[j.idx_q] if j.nq == 1 else -math.pi
            hi = m.upperPositionLimit[j.idx_q] if j.nq == 1 else math.pi
            self.joints.append((name, j.idx_q, j.nq, j.idx_v, lo, hi))

    def q_of(self, base_pos, quat_xyzw, joint_q):
        q = pin.neutral(self.model)
        q[0:3] = base_pos
        q[3:7] = quat_xyzw
        for name, iq, nq, _, _, _ in self.joints:
            x = joint_q.get(name, 0.0)
            if nq == 1:
                q[iq] = x
            else:
                q[iq], q[iq + 1] = math.cos(x), math.sin(x)
        return q

    def v_of(self, twist, joint_v):
        v = np.zeros(self.model.nv)
        v[0:6] = twist
        for name, _, _, iv, _, _ in self.joints:
            v[iv] = joint_v.get(name, 0.0)
        return v


def evaluate(robot, state, frames, rng):
    m, d = robot.model, robot.data
    jq = {k: s["q"] for k, s in state["joints"].items()}
    jv = {k: s["v"] for k, s in state["joints"].items()}
    q = robot.q_of(state["base_position"], state["base_quaternion_xyzw"], jq)
    v = robot.v_of(state["base_twist_local"], jv)
    a = rng.uniform(-1.0, 1.0, m.nv)
    M = pin.crba(m, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.nonLinearEffects(m, d, q, v).copy()
    g = pin.computeGeneralizedGravity(m, d, q).copy()
    tau = pin.rnea(m, d, q, v, a).copy()
    com = pin.centerOfMass(m, d, q, v).copy()
    jcom = pin.jacobianCenterOfMass(m, d, q).copy()
    pin.forwardKinematics(m, d, q, v)
    ke = pin.computeKineticEnergy(m, d)
    # Jacobians at q; velocities and classical accelerations at (q, v, 0).
    pin.computeJointJacobians(m, d, q)
    pin.forwardKinematics(m, d, q, v, np.zeros(m.nv))
    pin.updateFramePlacements(m, d)
    out_frames = {}
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for name in frames:
        fid = m.getFrameId(name)
        oMf = d.oMf[fid]
        J = pin.getFrameJacobian(m, d, fid, lwa)
        vel = pin.getFrameVelocity(m, d, fid, lwa)
        acc = pin.getFrameClassicalAcceleration(m, d, fid, lwa)
        out_frames[name] = {
            "position": oMf.translation.tolist(),
            "rotation": oMf.rotation.tolist(),
            "jacobian": J.tolist(),
            "velocity": np.concatenate([vel.linear, vel.angular]).tolist(),
            "jdot_v": np.concatenate([acc.linear, acc.angular]).tolist(),
        }
    return {
        "label": state["label"],
        "state": {k: state[k] for k in ("base_position", "base_quaternion_xyzw", "base_twist_local", "joints")},
        "qdd": a.tolist(),
        "M": M.tolist(),
        "h": h.tolist(),
        "g": g.tolist(),
        "tau": tau.tolist(),
        "com": com.tolist(),
        "com_jacobian": jcom.tolist(),
        "kinetic_energy": float(ke),
        "frames": out_frames,
    }


def states_for(robot, q_init, rng, n_random):
    states = [{
        "label": "homing",
        "base_position": [0.0, 0.0, 0.85],
        "base_quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
        "base_twist_local": [0.0] * 6,
        "joints": {name: {"q": q_init.get(name, 0.0), "v": 0.0} for name, *_ in robot.joints},
    }]
    for k in range(n_random):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        states.append({
            "label": f"random_{k}",
            "base_position": rng.uniform(-1.0, 1.0, 3).tolist(),
            "base_quaternion_xyzw": quat.tolist(),
            "base_twist_local": rng.uniform(-1.0, 1.0, 6).tolist(),
            "joints": {
                name: {"q": float(rng.uniform(lo, hi)), "v": float(rng.uniform(-2.0, 2.0))}
                for name, _, _, _, lo, hi in robot.joints
            },
        })
    return states


def make_fixture(label, urdf_rel, urdf_abs, yaml_abs, frames, out_name, seed):
    robot = Robot(urdf_abs)
    rng = np.random.default_rng(seed)
    q_init = read_q_init(yaml_abs) if yaml_abs else {}
    states = states_for(robot, q_init, rng, 4)
    fixture = {
        "generator": "daemon/model/tools/pinocchio_fixture.py",
        "pinocchio_version": pin.__version__,
        "robot": label,
        "urdf": urdf_rel,
        "gravity": robot.model.gravity.linear.tolist(),
        "nv": robot.model.nv,
        "total_mass": float(pin.computeTotalMass(robot.model)),
        "v_names": robot.v_names,
        "frames": frames,
        "states": [evaluate(robot, s, frames, rng) for s in states],
    }
    os.makedirs(FIXTURES, exist_ok=True)
    path = os.path.join(FIXTURES, out_name)
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(fixture, fh, indent=1)
        fh.write("\n")
    print(f"wrote {os.path.relpath(path, ROOT)} ({len(states)} states, nv={robot.model.nv})")
    return robot


def bench(robot, label, n=20000):
    m, d = robot.model, robot.data
    rng = np.random.default_rng(7)
    q = pin.randomConfiguration(m, np.maximum(m.lowerPositionLimit, -3), np.minimum(m.upperPositionLimit, 3))
    v = rng.uniform(-1, 1, m.nv)
    for _ in range(1000):
        pin.computeAllTerms(m, d, q, v)
    samples = []
    for _ in range(n):
        t = time.perf_counter()
        pin.computeAllTerms(m, d, q, v)
        samples.append((time.perf_counter() - t) * 1e6)
    samples.sort()
    t0 = time.perf_counter()
    for _ in range(n):
        pass
    loop = (time.perf_counter() - t0) / n * 1e6
    print(f"{label}: pinocchio {pin.__version__} computeAllTerms nv={m.nv}: "
          f"p50 {samples[n // 2]:.2f} us, p99 {samples[int(n * 0.99)]:.2f} us (python call included; "
          f"empty loop {loop:.3f} us)")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", action="store_true", help="also time Pinocchio's computeAllTerms")
    args = ap.parse_args()
    ours_rel = "config/robots/centauro/centauro.urdf"
    frames = ["base_link", "pelvis", "imu_link", "torso_2", "wheel_1", "ball1_tip",
              "contact_1", "contact_2", "contact_3", "contact_4"]
    ours = make_fixture("chiron centauro", ours_rel, os.path.join(ROOT, ours_rel),
                        os.path.join(ROOT, "config/robots/centauro/centauro.yaml"), frames,
                        "pinocchio_chiron_centauro.json", 20261214)
    shared = find_shared()
    ref = None
    if shared:
        ref_abs = os.path.join(shared, "reference/centauro/centauro.urdf")
        ref = make_fixture("reference centauro", "shared/reference/centauro/centauro.urdf", ref_abs,
                           os.path.join(shared, "reference/centauro/centauro.yaml"), frames,
                           "pinocchio_reference_centauro.json", 42)
    else:
        print("shared/ not found: reference fixture skipped", file=sys.stderr)
    if args.bench:
        bench(ours, "chiron centauro")
        if ref:
            bench(ref, "reference centauro")


if __name__ == "__main__":
    main()
