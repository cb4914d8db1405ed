//! The simulation core: builds the MuJoCo model (robot from URDF + terrain), integrates it under
//! joint set-points with the drive law at every physics substep, and reads the sensors.
//!
//! Frames: `world` (z up, ground at z = 0), `base` (the body carrying the free joint), the IMU
//! site's frame for the IMU values.

use chiron_ipc_types::{JointInfo, JointSetpoint, MAX_JOINTS, MAX_LEGS};
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_editing::MjsBody;

use crate::SimError;
use crate::config::{RobotYaml, SimConfig};
use crate::drive;
use crate::scenario::{
    Disturbance, Scenario, StepAxis, Terrain, block_height, rot_from_quat, rough_boxes,
};

/// Collision bits: robot geoms touch terrain geoms only (no self-collision, like the lab's
/// exclusion list but for every pair).
const ROBOT_CONTYPE: i32 = 2;
const ROBOT_CONAFFINITY: i32 = 1;
const TERRAIN_CONTYPE: i32 = 1;
const TERRAIN_CONAFFINITY: i32 = 2;

/// Name of the IMU site added to the IMU link.
const IMU_SITE: &str = "chiron_imu";

/// One actuated joint of the simulated robot.
#[derive(Debug, Clone)]
struct SimJoint {
    qadr: usize,
    dadr: usize,
    effort_max: f64,
}

/// A moving block of the `moving_blocks` terrain (eq. 4.1).
#[derive(Debug, Clone, Copy)]
struct MovingBlock {
    mocap: usize,
    xy: [f64; 2],
    half_height: f64,
    phase: f64,
}

/// Everything measured in one state read, plain data (SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurements {
    /// Simulated time, s.
    pub time_s: f64,
    /// IMU orientation in world, (x, y, z, w).
    pub imu_orientation_xyzw: [f64; 4],
    /// IMU angular velocity, IMU frame, rad/s.
    pub imu_gyro: [f64; 3],
    /// IMU specific force (gravity included), IMU frame, m/s².
    pub imu_accel: [f64; 3],
    /// Base position, world, m.
    pub base_position: [f64; 3],
    /// Base orientation, world, (x, y, z, w).
    pub base_orientation_xyzw: [f64; 4],
    /// Base twist in the base frame: linear m/s then angular rad/s.
    pub base_twist_local: [f64; 6],
    /// Contact force on each wheel (leg order), world, N.
    pub contact_force: [[f64; 3]; MAX_LEGS],
    /// Whether each wheel touches anything.
    pub in_contact: [bool; MAX_LEGS],
    /// Centre of each wheel (leg order), world, m.
    pub wheel_position: [[f64; 3]; MAX_LEGS],
}

/// The MuJoCo robot and its world.
pub struct Simulation {
    data: MjData<Box<MjModel>>,
    joints: Vec<SimJoint>,
    infos: Vec<JointInfo>,
    homing: Vec<JointSetpoint>,
    /// Drive effort applied at the last substep, per joint, N·m.
    efforts: Vec<f64>,
    base_body: usize,
    wheel_bodies: [usize; MAX_LEGS],
    /// Wheel rolling axes in their bodies' frames (unit), leg order.
    wheel_axes: [[f64; 3]; MAX_LEGS],
    /// The scenario's step platform (which side, height m), if any.
    step: Option<(StepAxis, f64)>,
    sensor_acc: usize,
    sensor_gyro: usize,
    sensor_quat: usize,
    blocks: Vec<MovingBlock>,
    /// Moving blocks: amplitude A (m), frequency f (Hz), offset p (m), start time (s).
    block_params: Option<(f64, f64, f64, f64)>,
    disturbances: Vec<Disturbance>,
    extra_wrench: Option<Disturbance>,
    substeps: u32,
    timestep: f64,
    /// Mass of the whole robot, kg.
    robot_mass: f64,
}

/// Name of the weld equality that fixes the base to the world in fixed-base scenarios.
const FIXED_BASE_WELD: &str = "chiron_fixed_base";

fn edit_err(what: &str, e: impl std::fmt::Display) -> SimError {
    SimError::Model(format!("{what}: {e}"))
}

impl Simulation {
    /// Builds the robot of `cfg` on the terrain of `scenario`, random parts seeded by `seed`,
    /// and places it at its homing posture (from the robot YAML's `q_init`, else all zeros)
    /// with the lowest wheel `spawn_clearance` above the ground.
    pub fn new(cfg: &SimConfig, scenario: &Scenario, seed: u64) -> Result<Self, SimError> {
        let robot_yaml = check_config(cfg)?;
        let mut spec = load_spec(&cfg.urdf)?;
        let probe = probe_robot(&mut spec, cfg)?;
        set_robot_collisions(&mut spec);
        add_wheel_cylinders(&mut spec, cfg, &probe)?;
        add_body_boxes(&mut spec, cfg)?;
        add_imu(&mut spec, cfg)?;
        set_joint_mechanics(&mut spec, cfg);
        if scenario.fixed_base {
            add_fixed_base_weld(&mut spec, &probe.base_name)?;
        }
        let mut block_specs = Vec::new();
        add_terrain(&mut spec, &scenario.terrain, seed, cfg, &mut block_specs)?;
        set_physics_options(&mut spec, cfg);
        let model = Box::new(
            spec.compile()
                .map_err(|e| SimError::Model(format!("{}: {e}", cfg.urdf.display())))?,
        );
        let IndexedJoints {
            joints,
            infos,
            homing,
            base_body,
        } = index_joints(&model, cfg, &robot_yaml)?;
        let wheel_bodies = wheel_bodies(&model, &probe.wheel_body_names)?;
        let [sensor_acc, sensor_gyro, sensor_quat] = imu_sensor_addresses(&model)?;
        let robot_mass = model.body_subtreemass()[base_body];
        let blocks = moving_blocks(&model, &block_specs, &scenario.terrain)?;
        let block_params = match scenario.terrain {
            Terrain::MovingBlocks {
                amplitude,
                frequency,
                offset,
                start,
                ..
            } => Some((amplitude, frequency, offset, start)),
            _ => None,
        };

        let n = joints.len();
        let mut sim = Simulation {
            data: MjData::new(model),
            joints,
            infos,
            homing,
            efforts: vec![0.0; n],
            base_body,
            wheel_bodies,
            wheel_axes: std::array::from_fn(|i| probe.wheel_axes[i]),
            step: match scenario.terrain {
                Terrain::Step { axis, height } => Some((axis, height)),
                _ => None,
            },
            sensor_acc,
            sensor_gyro,
            sensor_quat,
            blocks,
            block_params,
            disturbances: scenario.disturbances.clone(),
            extra_wrench: None,
            substeps: cfg.substeps(),
            timestep: cfg.timestep_s,
            robot_mass,
        };
        sim.place_at_homing(cfg);
        if scenario.fixed_base {
            sim.lift_and_lock_base(scenario.lift_height)?;
        }
        Ok(sim)
    }

    /// Fixed base: lifts the base `lift_height` m (≥ 0) above its spawn pose and welds it there.
    fn lift_and_lock_base(&mut self, lift_height: f64) -> Result<(), SimError> {
        if !(lift_height.is_finite() && lift_height >= 0.0) {
            return Err(SimError::Config(format!(
                "lift_height must be >= 0 m, got {lift_height}"
            )));
        }
        let qfree = self.base_qpos_adr();
        self.data.qpos_mut()[qfree + 2] += lift_height;
        let mut pose = [0.0; 7];
        pose.copy_from_slice(&self.data.qpos()[qfree..qfree + 7]);
        self.lock_base(&pose)?;
        self.data.forward();
        Ok(())
    }

    /// Sets the fixed-base weld to hold the base at `pose` (free-joint qpos: position m, then
    /// quaternion w, x, y, z; world frame). MuJoCo's weld (body 1 = base, body 2 = world) asks
    /// `x_base + R_base · relpos = R_world · anchor + x_world` and `q_world⁻¹ q_base relquat = 1`,
    /// so anchor = the base position, relpos = 0, relquat = the base quaternion's conjugate.
    fn lock_base(&mut self, pose: &[f64; 7]) -> Result<(), SimError> {
        let id = self
            .data
            .model()
            .name_to_id(MjtObjBase::mjOBJ_EQUALITY, FIXED_BASE_WELD)
            .ok_or_else(|| SimError::Model("fixed-base weld missing after compile".into()))?;
        // SAFETY: only the numeric data of an existing equality is written, no ids or sizes.
        let data = unsafe { self.data.model_mut().eq_data_mut() };
        let d = &mut data[id];
        d[..3].copy_from_slice(&pose[..3]);
        d[3..6].copy_from_slice(&[0.0; 3]);
        d[6..10].copy_from_slice(&[pose[3], -pose[4], -pose[5], -pose[6]]);
        d[10] = 1.0; // torquescale
        Ok(())
    }

    /// Puts the joints at the homing posture, the base level at the origin with the lowest wheel
    /// just above the ground, and the moving blocks (if any) under the wheels.
    fn place_at_homing(&mut self, cfg: &SimConfig) {
        let qfree = self.data.model().jnt_qposadr()
            [self.data.model().body_jntadr()[self.base_body] as usize] as usize;
        {
            let qpos = self.data.qpos_mut();
            qpos[qfree..qfree + 7].copy_from_slice(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        }
        for (j, sp) in self.joints.iter().zip(&self.homing) {
            self.data.qpos_mut()[j.qadr] = sp.q_ref;
        }
        self.data.forward_kinematics();
        let lowest = self
            .wheel_bodies
            .iter()
            .map(|&b| self.data.xpos()[b][2])
            .fold(f64::INFINITY, f64::min);
        let mut ground = 0.0;
        // Wheels that stand on a step platform or a block start on its top.
        let xy: Vec<[f64; 2]> = self
            .wheel_bodies
            .iter()
            .map(|&b| [self.data.xpos()[b][0], self.data.xpos()[b][1]])
            .collect();
        for (i, blk) in self.blocks.iter_mut().enumerate() {
            blk.xy = xy[i];
        }
        if let Some((a, f, p, start)) = self.block_params {
            ground = self
                .blocks
                .iter()
                .map(|b| block_height(a, f, b.phase, p, -start))
                .fold(0.0, f64::max);
        }
        let z0 = -lowest + cfg.wheel_radius + cfg.spawn_clearance + ground;
        self.data.qpos_mut()[qfree + 2] = z0;
        if let Some((axis, height)) = self.step {
            self.place_on_step(cfg, qfree, axis, height, &xy);
        }
        self.update_blocks();
        self.data.forward();
    }

    /// §5.4.1: spawns the robot with the wheels over the platform on its top, not inside it.
    /// The base is tilted about the step's axis so that the raised wheels are `height` m above
    /// the others — roll φ = asin(h / Δy) (+y side up), pitch θ = −asin(h / Δx) (front up),
    /// Δ the mean spacing of the raised and low wheels at the level homing posture `xy` — and
    /// then set at the height where the wheel nearest its surface clears it by
    /// `spawn_clearance`. MuJoCo would otherwise push wheels spawned inside the platform out
    /// sideways and tip the robot before any controller runs.
    fn place_on_step(
        &mut self,
        cfg: &SimConfig,
        qfree: usize,
        axis: StepAxis,
        height: f64,
        xy: &[[f64; 2]],
    ) {
        let k = match axis {
            StepAxis::Roll => 1,
            StepAxis::Pitch => 0,
        };
        let raised = |p: &[f64; 2]| p[k] > 0.0; // the platform's edge is on x = 0 or y = 0
        let mean = |up: bool| {
            let v: Vec<f64> = xy
                .iter()
                .filter(|p| raised(p) == up)
                .map(|p| p[k])
                .collect();
            if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let spacing = mean(true) - mean(false);
        if spacing.is_nan() || spacing <= height {
            return; // all wheels on one side: the level placement above already holds
        }
        let angle = (height / spacing).asin();
        let half = 0.5 * angle;
        let quat = match axis {
            StepAxis::Roll => [half.cos(), half.sin(), 0.0, 0.0],
            StepAxis::Pitch => [half.cos(), 0.0, -half.sin(), 0.0],
        };
        self.data.qpos_mut()[qfree + 3..qfree + 7].copy_from_slice(&quat);
        self.data.forward_kinematics();
        // lowest point of each wheel cylinder (radius r, width w, world axis a):
        // centre z − r √(1 − a_z²) − (w/2) |a_z|
        let mut lift = f64::NEG_INFINITY;
        for (i, &b) in self.wheel_bodies.iter().enumerate() {
            let m = self.data.xmat()[b];
            let a = self.wheel_axes[i];
            let az = m[6] * a[0] + m[7] * a[1] + m[8] * a[2];
            let low = self.data.xpos()[b][2]
                - cfg.wheel_radius * (1.0 - az * az).max(0.0).sqrt()
                - 0.5 * cfg.wheel_width * az.abs();
            let p = self.data.xpos()[b];
            let surface = if raised(&[p[0], p[1]]) { height } else { 0.0 };
            lift = lift.max(surface + cfg.spawn_clearance - low);
        }
        self.data.qpos_mut()[qfree + 2] += lift;
    }

    /// Moves the moving blocks to their eq. 4.1 height at the current time.
    fn update_blocks(&mut self) {
        let Some((a, f, p, start)) = self.block_params else {
            return;
        };
        let t = self.data.ffi().time - start;
        for i in 0..self.blocks.len() {
            let b = self.blocks[i];
            let top = block_height(a, f, b.phase, p, t); // eq. 4.1
            self.data.mocap_pos_mut()[b.mocap] = [b.xy[0], b.xy[1], top - b.half_height];
        }
    }

    /// The actuated joints in state/command order (names, limits).
    pub fn joints(&self) -> &[JointInfo] {
        &self.infos
    }

    /// The homing set-points: joint impedance to `q_init` with the robot YAML's `motor_pd` gains.
    pub fn homing_setpoints(&self) -> &[JointSetpoint] {
        &self.homing
    }

    /// The homing set-points with the wheels (joints named `j_wheel*`, CENTAURO's) turning at
    /// `speed` rad/s so that the robot rolls forward along +x: the wheel axes of legs 2 and 3
    /// are mirrored, so those turn at `-speed`. For tests and benchmarks that drive the robot
    /// into the terrain.
    pub fn rolling_setpoints(&self, speed: f64) -> Vec<JointSetpoint> {
        let mut sp = self.homing.clone();
        for (i, j) in self.infos.iter().enumerate() {
            if j.name().starts_with("j_wheel") {
                sp[i].qd_ref = if j.name().ends_with('2') || j.name().ends_with('3') {
                    -speed
                } else {
                    speed
                };
            }
        }
        sp
    }

    /// Total robot mass, kg.
    pub fn robot_mass(&self) -> f64 {
        self.robot_mass
    }

    /// Physics steps per control period.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// Physics time step, s.
    pub fn timestep(&self) -> f64 {
        self.timestep
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.data.ffi().time
    }

    /// Sets (or clears) an extra base wrench, on top of the scenario's disturbances.
    pub fn set_wrench(&mut self, wrench: Option<Disturbance>) {
        self.extra_wrench = wrench;
    }

    /// Joint positions (rad), velocities (rad/s) and last applied efforts (N·m), per joint.
    pub fn joint_state(&self, i: usize) -> (f64, f64, f64) {
        let j = &self.joints[i];
        (
            self.data.qpos()[j.qadr],
            self.data.qvel()[j.dadr],
            self.efforts[i],
        )
    }

    /// Advances one control period (`substeps` physics steps) under `setpoints` (one per joint,
    /// joint order; missing entries mean "off"). The drive law runs at every substep with the
    /// positions and velocities of that substep. Allocates nothing.
    pub fn step_period(&mut self, setpoints: &[JointSetpoint]) {
        for _ in 0..self.substeps {
            self.step_once(setpoints);
        }
    }

    /// One physics step (timestep s) under `setpoints`.
    pub fn step_once(&mut self, setpoints: &[JointSetpoint]) {
        for (i, j) in self.joints.iter().enumerate() {
            let sp = setpoints.get(i).unwrap_or(&JointSetpoint::OFF);
            let q = self.data.qpos()[j.qadr];
            let qd = self.data.qvel()[j.dadr];
            let tau = drive::joint_effort(sp, q, qd, j.effort_max);
            self.efforts[i] = tau;
        }
        for (i, j) in self.joints.iter().enumerate() {
            self.data.qfrc_applied_mut()[j.dadr] = self.efforts[i];
        }
        let t = self.data.ffi().time;
        let mut w = [0.0; 6];
        for d in self.disturbances.iter().chain(self.extra_wrench.iter()) {
            if d.active(t) {
                for k in 0..3 {
                    w[k] += d.force[k];
                    w[k + 3] += d.torque[k];
                }
            }
        }
        self.data.xfrc_applied_mut()[self.base_body] = w;
        self.update_blocks();
        self.data.step();
    }

    fn base_qpos_adr(&self) -> usize {
        self.data.model().jnt_qposadr()[self.data.model().body_jntadr()[self.base_body] as usize]
            as usize
    }

    /// Reads the IMU, the base ground truth and the wheel contact forces.
    pub fn measure(&self) -> Measurements {
        let d = &self.data;
        let m = d.model();
        let s = d.sensordata();
        let acc = [
            s[self.sensor_acc],
            s[self.sensor_acc + 1],
            s[self.sensor_acc + 2],
        ];
        let gyro = [
            s[self.sensor_gyro],
            s[self.sensor_gyro + 1],
            s[self.sensor_gyro + 2],
        ];
        let qs = &s[self.sensor_quat..self.sensor_quat + 4];
        let qfree = m.jnt_qposadr()[m.body_jntadr()[self.base_body] as usize] as usize;
        let vfree = m.jnt_dofadr()[m.body_jntadr()[self.base_body] as usize] as usize;
        let qpos = d.qpos();
        let qvel = d.qvel();
        let bq = [
            qpos[qfree + 3],
            qpos[qfree + 4],
            qpos[qfree + 5],
            qpos[qfree + 6],
        ];
        let r = rot_from_quat(&bq);
        // Free joint: linear velocity in world, angular velocity in the body frame.
        let vw = [qvel[vfree], qvel[vfree + 1], qvel[vfree + 2]];
        let vl = [
            r[0][0] * vw[0] + r[1][0] * vw[1] + r[2][0] * vw[2],
            r[0][1] * vw[0] + r[1][1] * vw[1] + r[2][1] * vw[2],
            r[0][2] * vw[0] + r[1][2] * vw[1] + r[2][2] * vw[2],
        ];
        let mut contact_force = [[0.0; 3]; MAX_LEGS];
        let mut in_contact = [false; MAX_LEGS];
        let geom_body = m.geom_bodyid();
        for (ci, c) in d.contact().iter().enumerate() {
            for (side, &g) in c.geom.iter().enumerate() {
                let body = geom_body[g as usize] as usize;
                if let Some(leg) = self.wheel_bodies.iter().position(|&b| b == body) {
                    let f = d.contact_force(ci);
                    // Contact frame rows: normal (geom1 → geom2), then tangents; the force acts
                    // on geom2, the opposite on geom1.
                    let sign = if side == 1 { 1.0 } else { -1.0 };
                    for (k, fk) in contact_force[leg].iter_mut().enumerate() {
                        *fk += sign
                            * (c.frame[k] * f[0] + c.frame[3 + k] * f[1] + c.frame[6 + k] * f[2]);
                    }
                    in_contact[leg] = true;
                }
            }
        }
        Measurements {
            time_s: d.ffi().time,
            imu_orientation_xyzw: [qs[1], qs[2], qs[3], qs[0]],
            imu_gyro: gyro,
            imu_accel: acc,
            base_position: [qpos[qfree], qpos[qfree + 1], qpos[qfree + 2]],
            base_orientation_xyzw: [bq[1], bq[2], bq[3], bq[0]],
            base_twist_local: [
                vl[0],
                vl[1],
                vl[2],
                qvel[vfree + 3],
                qvel[vfree + 4],
                qvel[vfree + 5],
            ],
            contact_force,
            in_contact,
            wheel_position: self.wheel_bodies.map(|b| d.xpos()[b]),
        }
    }

    /// Full generalised position and velocity (for determinism checks).
    pub fn qpos_qvel(&self) -> (Vec<f64>, Vec<f64>) {
        (self.data.qpos().to_vec(), self.data.qvel().to_vec())
    }
}

/// Checks the configuration values [`Simulation::new`] needs (URDF present, four wheel joints,
/// positive time step and wheel size) and reads the robot YAML (defaults without one).
fn check_config(cfg: &SimConfig) -> Result<RobotYaml, SimError> {
    let urdf = &cfg.urdf;
    if !urdf.is_file() {
        return Err(SimError::Config(format!(
            "robot URDF {} does not exist",
            urdf.display()
        )));
    }
    if cfg.wheel_joints.len() != MAX_LEGS {
        return Err(SimError::Config(format!(
            "wheel_joints must name {MAX_LEGS} wheel joints (leg order 1..4), got {:?}",
            cfg.wheel_joints
        )));
    }
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(cfg.timestep_s) && positive(cfg.wheel_radius) && positive(cfg.wheel_width)) {
        return Err(SimError::Config(
            "timestep_s, wheel_radius and wheel_width must be positive".into(),
        ));
    }
    match &cfg.robot_yaml {
        Some(p) if p.is_file() => RobotYaml::from_file(p),
        Some(p) => Err(SimError::Config(format!(
            "robot YAML {} does not exist",
            p.display()
        ))),
        None => Ok(RobotYaml::default()),
    }
}

/// The URDF as a MuJoCo spec: static bodies kept, inertias balanced, meshes removed.
fn load_spec(urdf: &std::path::Path) -> Result<MjSpec, SimError> {
    let mut spec =
        MjSpec::from_xml(urdf).map_err(|e| SimError::Model(format!("{}: {e}", urdf.display())))?;
    spec.compiler_mut().set_fusestatic(false);
    spec.compiler_mut().set_balanceinertia(true);
    strip_meshes(&mut spec)?;
    Ok(spec)
}

/// What a first compile of the robot tells: the wheels' bodies and axes, and the name of the
/// floating base body.
struct RobotProbe {
    /// Body of each wheel joint, leg order.
    wheel_body_names: Vec<String>,
    /// Each wheel joint's axis in its body's frame, leg order.
    wheel_axes: Vec<[f64; 3]>,
    /// The body of the one free joint ("" if it has no name).
    base_name: String,
}

/// Compiles the spec once to find the wheels and the base, and checks the names the
/// configuration gives (wheel joints, IMU link) and that there is exactly one floating joint.
fn probe_robot(spec: &mut MjSpec, cfg: &SimConfig) -> Result<RobotProbe, SimError> {
    let urdf = &cfg.urdf;
    let probe = spec
        .compile()
        .map_err(|e| SimError::Model(format!("{}: {e}", urdf.display())))?;
    let mut wheel_axes = Vec::new();
    let mut wheel_body_names = Vec::new();
    for name in &cfg.wheel_joints {
        let Some(j) = probe.name_to_id(MjtObjBase::mjOBJ_JOINT, name) else {
            return Err(SimError::Config(format!(
                "wheel joint '{name}' (from config wheel_joints) is not a joint of {}",
                urdf.display()
            )));
        };
        let b = probe.jnt_bodyid()[j] as usize;
        wheel_axes.push(probe.jnt_axis()[j]);
        wheel_body_names.push(
            probe
                .id_to_name(MjtObjBase::mjOBJ_BODY, b)
                .unwrap_or("")
                .to_string(),
        );
    }
    if probe
        .name_to_id(MjtObjBase::mjOBJ_BODY, &cfg.imu_link)
        .is_none()
    {
        return Err(SimError::Config(format!(
            "IMU link '{}' is not a link of {}",
            cfg.imu_link,
            urdf.display()
        )));
    }
    let free_joints = probe
        .jnt_type()
        .iter()
        .filter(|t| **t == MjtJoint::mjJNT_FREE)
        .count();
    if free_joints != 1 {
        return Err(SimError::Config(format!(
            "{} must have exactly one floating joint to the world (found {free_joints})",
            urdf.display()
        )));
    }
    let base_name = probe
        .jnt_type()
        .iter()
        .position(|t| *t == MjtJoint::mjJNT_FREE)
        .and_then(|j| probe.id_to_name(MjtObjBase::mjOBJ_BODY, probe.jnt_bodyid()[j] as usize))
        .unwrap_or("")
        .to_string();
    Ok(RobotProbe {
        wheel_body_names,
        wheel_axes,
        base_name,
    })
}

/// Robot geoms collide with the terrain only (no self-collision).
fn set_robot_collisions(spec: &mut MjSpec) {
    for g in spec.geom_iter_mut() {
        g.set_contype(ROBOT_CONTYPE);
        g.set_conaffinity(ROBOT_CONAFFINITY);
        g.set_condim(3);
    }
}

/// Replaces each wheel body's geoms by one cylinder of the configured radius and width along
/// the wheel joint's axis.
fn add_wheel_cylinders(
    spec: &mut MjSpec,
    cfg: &SimConfig,
    probe: &RobotProbe,
) -> Result<(), SimError> {
    for (body_name, axis) in probe.wheel_body_names.iter().zip(&probe.wheel_axes) {
        let body = spec
            .body_mut(body_name)
            .ok_or_else(|| SimError::Model(format!("wheel body {body_name} vanished")))?;
        while let Some(g) = body.geom_iter_mut(false).next() {
            unsafe { g.delete() }.map_err(|e| edit_err("deleting a wheel geom", e))?;
        }
        let h = cfg.wheel_width / 2.0;
        body.add_geom()
            .with_type(MjtGeomBase::mjGEOM_CYLINDER)
            .with_size([cfg.wheel_radius, 0.0, 0.0])
            .with_fromto([
                -h * axis[0],
                -h * axis[1],
                -h * axis[2],
                h * axis[0],
                h * axis[1],
                h * axis[2],
            ])
            .with_friction([cfg.ground_friction, 0.005, 0.0001])
            .with_contype(ROBOT_CONTYPE)
            .with_conaffinity(ROBOT_CONAFFINITY)
            .with_condim(3)
            .set_name(&format!("chiron_wheel_{body_name}"))
            .map_err(|e| edit_err("naming a wheel geom", e))?;
    }
    Ok(())
}

/// The configuration's `body_boxes`: collision boxes added to links (e.g. the pelvis).
fn add_body_boxes(spec: &mut MjSpec, cfg: &SimConfig) -> Result<(), SimError> {
    for bb in &cfg.body_boxes {
        let body = spec.body_mut(&bb.link).ok_or_else(|| {
            SimError::Config(format!(
                "body_boxes: link '{}' is not a link of {}",
                bb.link,
                cfg.urdf.display()
            ))
        })?;
        body.add_geom()
            .with_type(MjtGeomBase::mjGEOM_BOX)
            .with_size(bb.half_size)
            .with_pos(bb.pos)
            .with_contype(ROBOT_CONTYPE)
            .with_conaffinity(ROBOT_CONAFFINITY)
            .with_condim(3);
    }
    Ok(())
}

/// The IMU: a site on the IMU link with an accelerometer, a gyro and an orientation sensor.
fn add_imu(spec: &mut MjSpec, cfg: &SimConfig) -> Result<(), SimError> {
    let body = spec
        .body_mut(&cfg.imu_link)
        .ok_or_else(|| SimError::Model("IMU link vanished".into()))?;
    body.add_site()
        .set_name(IMU_SITE)
        .map_err(|e| edit_err("naming the IMU site", e))?;
    for (ty, name) in [
        (MjtSensor::mjSENS_ACCELEROMETER, "chiron_imu_acc"),
        (MjtSensor::mjSENS_GYRO, "chiron_imu_gyro"),
        (MjtSensor::mjSENS_FRAMEQUAT, "chiron_imu_quat"),
    ] {
        let s = spec
            .add_sensor()
            .with_type(ty)
            .with_objtype(MjtObjBase::mjOBJ_SITE)
            .with_objname(IMU_SITE);
        s.set_name(name)
            .map_err(|e| edit_err("naming a sensor", e))?;
    }
    Ok(())
}

/// Joint damping, friction and armature (the drives' mechanics) on every joint but the free
/// one.
fn set_joint_mechanics(spec: &mut MjSpec, cfg: &SimConfig) {
    for j in spec.joint_iter_mut() {
        if j.type_() == MjtJoint::mjJNT_FREE {
            continue;
        }
        j.damping_mut()[0] = cfg.joint_damping;
        j.set_frictionloss(cfg.joint_friction);
        j.set_armature(cfg.joint_armature);
    }
}

/// Fixed base (§4.1, Fig. 4.1a): a weld of the base to the world, so the base does not
/// accelerate within a step. Resetting the free joint after each step alone would let the
/// whole robot free-fall during the step: the legs would feel no gravity relative to the base
/// and a gravity-compensating controller would lift them. The weld's pose is set once the
/// spawn pose is known (`lock_base`).
fn add_fixed_base_weld(spec: &mut MjSpec, base_name: &str) -> Result<(), SimError> {
    if base_name.is_empty() {
        return Err(SimError::Model("the floating base body has no name".into()));
    }
    let eq = spec
        .add_equality()
        .with_type(MjtEq::mjEQ_WELD)
        .with_objtype(MjtObjBase::mjOBJ_BODY);
    eq.set_name1(base_name);
    eq.set_name(FIXED_BASE_WELD)
        .map_err(|e| edit_err("naming the fixed-base weld", e))
}

/// Physics options like the lab's sim_opt.xml: time step, impedance ratio, elliptic cones.
fn set_physics_options(spec: &mut MjSpec, cfg: &SimConfig) {
    let opt = spec.option_mut();
    opt.timestep = cfg.timestep_s;
    opt.impratio = cfg.impratio;
    opt.cone = MjtCone::mjCONE_ELLIPTIC as i32;
}

/// The actuated joints of the compiled model, in model order.
struct IndexedJoints {
    joints: Vec<SimJoint>,
    infos: Vec<JointInfo>,
    /// Homing set-point per joint (`q_init` and `motor_pd` of the robot YAML).
    homing: Vec<JointSetpoint>,
    /// The body of the free joint.
    base_body: usize,
}

/// Indexes the hinge and slide joints of `model` (addresses, limits, homing set-points),
/// takes the effort and velocity limits from the URDF as the other HALs read them, and checks
/// that the messages can carry them all.
fn index_joints(
    model: &MjModel,
    cfg: &SimConfig,
    robot_yaml: &RobotYaml,
) -> Result<IndexedJoints, SimError> {
    let mut joints = Vec::new();
    let mut infos = Vec::new();
    let mut homing = Vec::new();
    let mut base_body = 0;
    let njnt = model.ffi().njnt as usize;
    for j in 0..njnt {
        let ty = model.jnt_type()[j];
        if ty == MjtJoint::mjJNT_FREE {
            base_body = model.jnt_bodyid()[j] as usize;
            continue;
        }
        if ty != MjtJoint::mjJNT_HINGE && ty != MjtJoint::mjJNT_SLIDE {
            continue;
        }
        let name = model
            .id_to_name(MjtObjBase::mjOBJ_JOINT, j)
            .unwrap_or("")
            .to_string();
        let effort_max = if model.jnt_actfrclimited()[j] {
            let r = model.jnt_actfrcrange()[j];
            r[1].abs().max(r[0].abs())
        } else {
            cfg.default_effort_max
        };
        let (lo, hi) = if model.jnt_limited()[j] {
            let r = model.jnt_range()[j];
            (r[0], r[1])
        } else {
            (f64::NEG_INFINITY, f64::INFINITY)
        };
        let info = JointInfo::new(&name, lo, hi, f64::INFINITY, effort_max).ok_or_else(|| {
            SimError::Config(format!(
                "joint name '{name}' is longer than the message allows"
            ))
        })?;
        let q0 = robot_yaml.q_init.get(&name).copied().unwrap_or(0.0);
        let (kp, kd) = robot_yaml.gains(&name).unwrap_or((0.0, 0.0));
        homing.push(JointSetpoint {
            mode: chiron_ipc_types::JointMode::Impedance as u32,
            q_ref: q0,
            kp,
            kd,
            ..JointSetpoint::OFF
        });
        joints.push(SimJoint {
            qadr: model.jnt_qposadr()[j] as usize,
            dadr: model.jnt_dofadr()[j] as usize,
            effort_max,
        });
        infos.push(info);
    }
    // Effort and velocity limits as the other HALs read them (urdf-rs); MuJoCo's own values
    // stay where urdf-rs cannot read the file or lacks the joint.
    if let Ok(urdf_joints) = chiron_hal::robot::joints_from_urdf_file(&cfg.urdf) {
        for (info, sj) in infos.iter_mut().zip(joints.iter_mut()) {
            if let Some(u) = urdf_joints.iter().find(|u| u.name() == info.name()) {
                info.velocity_max = u.velocity_max;
                if u.effort_max > 0.0 && u.effort_max.is_finite() {
                    info.effort_max = u.effort_max;
                    sj.effort_max = u.effort_max;
                }
            }
        }
    }
    if joints.len() > MAX_JOINTS {
        return Err(SimError::Config(format!(
            "{} has {} actuated joints; the messages carry at most {MAX_JOINTS}",
            cfg.urdf.display(),
            joints.len()
        )));
    }
    Ok(IndexedJoints {
        joints,
        infos,
        homing,
        base_body,
    })
}

/// The compiled model's wheel bodies, leg order.
fn wheel_bodies(model: &MjModel, names: &[String]) -> Result<[usize; MAX_LEGS], SimError> {
    let mut wheel_bodies = [0usize; MAX_LEGS];
    for (i, name) in names.iter().enumerate() {
        wheel_bodies[i] = model
            .name_to_id(MjtObjBase::mjOBJ_BODY, name)
            .ok_or_else(|| SimError::Model(format!("wheel body {name} missing after compile")))?;
    }
    Ok(wheel_bodies)
}

/// Sensor-data addresses of the IMU's accelerometer, gyro and orientation.
fn imu_sensor_addresses(model: &MjModel) -> Result<[usize; 3], SimError> {
    let sensor = |n: &str| -> Result<usize, SimError> {
        let id = model
            .name_to_id(MjtObjBase::mjOBJ_SENSOR, n)
            .ok_or_else(|| SimError::Model(format!("sensor {n} missing")))?;
        Ok(model.sensor_adr()[id] as usize)
    };
    Ok([
        sensor("chiron_imu_acc")?,
        sensor("chiron_imu_gyro")?,
        sensor("chiron_imu_quat")?,
    ])
}

/// The moving blocks of the `moving_blocks` terrain (eq. 4.1): their mocap bodies, half
/// heights and phases (placed under the wheels by `place_at_homing`).
fn moving_blocks(
    model: &MjModel,
    block_specs: &[(String, f64)],
    terrain: &Terrain,
) -> Result<Vec<MovingBlock>, SimError> {
    let mut blocks = Vec::new();
    for (i, (name, half_height)) in block_specs.iter().enumerate() {
        let b = model
            .name_to_id(MjtObjBase::mjOBJ_BODY, name)
            .ok_or_else(|| SimError::Model(format!("block {name} missing")))?;
        let phase = match terrain {
            Terrain::MovingBlocks { phase, .. } => phase[i],
            _ => 0.0,
        };
        blocks.push(MovingBlock {
            mocap: model.body_mocapid()[b] as usize,
            xy: [0.0, 0.0],
            half_height: *half_height,
            phase,
        });
    }
    Ok(blocks)
}

/// Deletes every mesh geom and mesh asset (MuJoCo parses URDF meshes by name only).
fn strip_meshes(spec: &mut MjSpec) -> Result<(), SimError> {
    while let Some(g) = spec
        .geom_iter_mut()
        .find(|g| g.type_() == MjtGeomBase::mjGEOM_MESH)
    {
        unsafe { g.delete() }.map_err(|e| edit_err("deleting a mesh geom", e))?;
    }
    while let Some(m) = spec.mesh_iter_mut().next() {
        unsafe { m.delete() }.map_err(|e| edit_err("deleting a mesh", e))?;
    }
    Ok(())
}

fn terrain_geom(body: &mut MjsBody, half: [f64; 3], pos: [f64; 3], quat: [f64; 4], friction: f64) {
    body.add_geom()
        .with_type(MjtGeomBase::mjGEOM_BOX)
        .with_size(half)
        .with_pos(pos)
        .with_quat(quat)
        .with_friction([friction, 0.005, 0.0001])
        .with_contype(TERRAIN_CONTYPE)
        .with_conaffinity(TERRAIN_CONAFFINITY)
        .with_condim(3);
}

/// Adds the ground and the terrain of `terrain` to the world body.
fn add_terrain(
    spec: &mut MjSpec,
    terrain: &Terrain,
    seed: u64,
    cfg: &SimConfig,
    blocks: &mut Vec<(String, f64)>,
) -> Result<(), SimError> {
    let mu = cfg.ground_friction;
    let world = spec.world_body_mut();
    world
        .add_geom()
        .with_type(MjtGeomBase::mjGEOM_PLANE)
        .with_size([50.0, 50.0, 0.1])
        .with_friction([mu, 0.005, 0.0001])
        .with_contype(TERRAIN_CONTYPE)
        .with_conaffinity(TERRAIN_CONAFFINITY)
        .with_condim(3)
        .set_name("chiron_ground")
        .map_err(|e| edit_err("naming the ground", e))?;
    let id = [1.0, 0.0, 0.0, 0.0];
    match terrain {
        Terrain::Flat => {}
        Terrain::Rough { .. } => {
            for b in rough_boxes(terrain, seed) {
                terrain_geom(world, b.half_size, b.pos, b.quat, mu);
            }
        }
        Terrain::LabCourse => {
            for b in crate::scenario::lab_course_boxes() {
                terrain_geom(world, b.half_size, b.pos, b.quat, mu);
            }
        }
        Terrain::MovingBlocks {
            half_size,
            amplitude,
            offset,
            ..
        } => {
            // Tall enough to reach below the ground at the lowest point of eq. 4.1.
            let half_height = ((amplitude.abs() + offset.abs()) / 2.0 + 0.1).max(0.1);
            for i in 0..MAX_LEGS {
                let name = format!("chiron_block_{}", i + 1);
                let body = world.add_body().with_mocap(true);
                body.set_name(&name)
                    .map_err(|e| edit_err("naming a block", e))?;
                terrain_geom(
                    body,
                    [half_size[0], half_size[1], half_height],
                    [0.0; 3],
                    id,
                    mu,
                );
                blocks.push((name, half_height));
            }
        }
        Terrain::Step { axis, height } => {
            // Platform edge on the robot's centre line, 3 m long beyond it.
            let (pos, half) = match axis {
                StepAxis::Roll => ([0.0, 1.5, height / 2.0], [2.0, 1.5, height / 2.0]),
                StepAxis::Pitch => ([1.5, 0.0, height / 2.0], [1.5, 2.0, height / 2.0]),
            };
            terrain_geom(world, half, pos, id, mu);
        }
        Terrain::Ramp {
            slope,
            x_start,
            length,
        } => {
            let thick = 0.05;
            let (s, c) = slope.sin_cos();
            // Box whose top face starts at (x_start, 0) and rises with `slope`.
            let centre_top = [x_start + c * length / 2.0, 0.0, s * length / 2.0];
            let pos = [centre_top[0] + s * thick, 0.0, centre_top[2] - c * thick];
            let q = [(-slope / 2.0).cos(), 0.0, (-slope / 2.0).sin(), 0.0];
            terrain_geom(world, [length / 2.0, 2.0, thick], pos, q, mu);
            let top = s * length;
            terrain_geom(
                world,
                [2.0, 2.0, top / 2.0],
                [x_start + c * length + 2.0, 0.0, top / 2.0],
                id,
                mu,
            );
        }
    }
    Ok(())
}
