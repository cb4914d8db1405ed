//! Simulation-core tests that need no daemon: the robot loads, stands under joint PD at its
//! homing posture, runs deterministically, and bad input gives clear errors.

use chiron_sim_hal::SimError;
use chiron_sim_hal::config::SimConfig;
use chiron_sim_hal::scenario::Terrain;
use chiron_sim_hal::scenario::{Scenario, rpy_from_quat};
use chiron_sim_hal::sim::Simulation;
use std::path::{Path, PathBuf};

fn repo_root() -> PathBuf {
    chiron_sim_hal::find_repo_root(Path::new(env!("CARGO_MANIFEST_DIR"))).expect("repository root")
}

fn default_config() -> SimConfig {
    let mut cfg = SimConfig::default();
    cfg.resolve_paths(&repo_root());
    cfg
}

fn scenarios() -> PathBuf {
    repo_root().join("config").join("scenarios")
}

/// Runs `seconds` of simulated time under the homing set-points; returns (min base z, max base z,
/// max |roll|/|pitch|) over the second half and the final measurements.
fn stand(sim: &mut Simulation, seconds: f64) -> (f64, f64, f64) {
    let sp = sim.homing_setpoints().to_vec();
    let periods = (seconds / (sim.timestep() * sim.substeps() as f64)).round() as usize;
    let (mut zmin, mut zmax, mut tilt) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for k in 0..periods {
        sim.step_period(&sp);
        if k >= periods / 2 {
            let m = sim.measure();
            let q = m.base_orientation_xyzw;
            let rpy = rpy_from_quat(&[q[3], q[0], q[1], q[2]]);
            zmin = zmin.min(m.base_position[2]);
            zmax = zmax.max(m.base_position[2]);
            tilt = tilt.max(rpy[0].abs()).max(rpy[1].abs());
        }
    }
    (zmin, zmax, tilt)
}

#[test]
fn project_robot_stands_at_homing_on_flat_ground() {
    let cfg = default_config();
    let mut sim = Simulation::new(&cfg, &Scenario::flat(), 1).expect("robot loads");
    assert!(sim.joints().len() >= 24, "joints: {}", sim.joints().len());
    let z0 = sim.measure().base_position[2];
    let (zmin, zmax, tilt) = stand(&mut sim, 3.0);
    let m = sim.measure();
    eprintln!(
        "z0 {z0:.4} zmin {zmin:.4} zmax {zmax:.4} tilt {tilt:.4} fz {:?}",
        m.contact_force.map(|f| f[2])
    );
    // Stands: the base stays within 5 cm of its spawn height and within 3 degrees of level.
    assert!(
        zmin > z0 - 0.05 && zmax < z0 + 0.02,
        "base height {zmin}..{zmax}, spawn {z0}"
    );
    assert!(tilt < 3f64.to_radians(), "tilt {tilt} rad");
    // All four wheels carry the weight.
    let total: f64 = m.contact_force.iter().map(|f| f[2]).sum();
    let weight = sim.robot_mass() * 9.81;
    assert!(
        m.in_contact.iter().all(|c| *c),
        "contacts {:?}",
        m.in_contact
    );
    assert!(
        (total - weight).abs() < 0.05 * weight,
        "sum fz {total} vs weight {weight}"
    );
    // At rest the IMU reads +g along its z axis.
    assert!(
        (m.imu_accel[2] - 9.81).abs() < 0.3,
        "imu acc {:?}",
        m.imu_accel
    );
}

fn shared_reference() -> Option<PathBuf> {
    let mut dir = repo_root();
    loop {
        let p = dir.join("shared").join("reference").join("centauro");
        if p.join("centauro.urdf").is_file() {
            return Some(p);
        }
        if !dir.pop() {
            return None;
        }
    }
}

#[test]
fn real_centauro_urdf_stands_too() {
    let Some(reference) = shared_reference() else {
        panic!("shared/reference/centauro not found beside the repository");
    };
    let mut cfg = default_config();
    cfg.urdf = reference.join("centauro.urdf");
    cfg.robot_yaml = Some(reference.join("centauro.yaml"));
    let mut sim = Simulation::new(&cfg, &Scenario::flat(), 0).expect("reference robot loads");
    assert_eq!(sim.joints().len(), 39);
    assert!(
        (sim.robot_mass() - 117.0).abs() < 2.0,
        "mass {}",
        sim.robot_mass()
    );
    let z0 = sim.measure().base_position[2];
    let (zmin, zmax, tilt) = stand(&mut sim, 2.0);
    assert!(
        zmin > z0 - 0.05 && zmax < z0 + 0.02,
        "base height {zmin}..{zmax}, spawn {z0}"
    );
    assert!(tilt < 3f64.to_radians(), "tilt {tilt} rad");
}

/// Same seed → bit-identical trajectory; another seed → another rough terrain → another one.
/// Both runs of the second half are the same rough scenario, the same drive and the same number
/// of steps: only the seed differs (the seed shapes nothing but the terrain). The boxes' area
/// starts 1 m behind the robot, so it stands and drives among the boxes from the first step and
/// each seed's terrain is felt (with the shipped 1 m ahead it would not reach them in 1 s).
#[test]
fn lockstep_core_is_deterministic() {
    let cfg = default_config();
    let mut scenario = Scenario::load(&scenarios(), "rough").unwrap();
    let Terrain::Rough { x_start, .. } = &mut scenario.terrain else {
        panic!("rough is not a rough terrain: {:?}", scenario.terrain)
    };
    *x_start = -1.0;
    let run = |seed: u64| {
        let mut sim = Simulation::new(&cfg, &scenario, seed).unwrap();
        // Drive the wheels forward so the robot meets the boxes.
        let sp = sim.rolling_setpoints(4.0);
        let mut trace = Vec::new();
        for _ in 0..500 {
            sim.step_period(&sp);
            let m = sim.measure();
            trace.push((m.base_position, m.imu_accel, m.contact_force));
        }
        (trace, sim.qpos_qvel())
    };
    let a = run(11);
    let b = run(11);
    assert!(a == b, "two runs with seed 11 differ");
    let c = run(12);
    let first_difference = a.0.iter().zip(&c.0).position(|(x, y)| x != y);
    eprintln!("seeds 11 and 12: trajectories first differ at step {first_difference:?} of 500");
    assert!(
        first_difference.is_some(),
        "seeds 11 and 12 give the same trajectory over the same rough scenario"
    );
    assert!(a.1 != c.1, "seeds 11 and 12 end in the same state");
}

#[test]
fn every_shipped_scenario_loads_and_builds() {
    let cfg = default_config();
    let names = Scenario::list(&scenarios());
    for required in [
        "flat",
        "rough",
        "moving_blocks",
        "step_roll",
        "step_pitch",
        "ramp",
        "push",
    ] {
        assert!(
            names.iter().any(|n| n == required),
            "missing scenario {required}: {names:?}"
        );
    }
    for name in names {
        let sc = Scenario::load(&scenarios(), &name).unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut sim = Simulation::new(&cfg, &sc, 5).unwrap_or_else(|e| panic!("{name}: {e}"));
        let sp = sim.homing_setpoints().to_vec();
        for _ in 0..50 {
            sim.step_period(&sp);
        }
        let m = sim.measure();
        assert!(
            m.base_position.iter().all(|v| v.is_finite()),
            "{name}: {:?}",
            m.base_position
        );
    }
}

#[test]
fn moving_blocks_lift_the_wheels() {
    let cfg = default_config();
    let sc = Scenario::load(&scenarios(), "moving_blocks").unwrap();
    let Terrain::MovingBlocks { frequency, .. } = sc.terrain else {
        panic!("not moving blocks")
    };
    let mut sim = Simulation::new(&cfg, &sc, 0).unwrap();
    let sp = sim.homing_setpoints().to_vec();
    // Over one full period of eq. 4.1 the blocks (0..0.25 m, phase-shifted) heave the base.
    let periods = (1.0 / frequency / 0.002) as usize;
    let (mut zmin, mut zmax) = (f64::MAX, f64::MIN);
    for k in 0..periods {
        sim.step_period(&sp);
        if k > 100 {
            let z = sim.measure().base_position[2];
            zmin = zmin.min(z);
            zmax = zmax.max(z);
        }
    }
    assert!(zmax - zmin > 0.05, "base height only ranged {zmin}..{zmax}");
}

#[test]
fn push_disturbance_moves_the_base_sideways() {
    let cfg = default_config();
    let sc = Scenario::load(&scenarios(), "push").unwrap();
    let mut sim = Simulation::new(&cfg, &sc, 0).unwrap();
    let sp = sim.homing_setpoints().to_vec();
    let mut vy_max = 0.0f64;
    for _ in 0..1250 {
        sim.step_period(&sp);
        let m = sim.measure();
        vy_max = vy_max.max(m.base_twist_local[1]);
    }
    assert!(vy_max > 0.05, "base y velocity peaked at {vy_max} m/s");
}

#[test]
fn unknown_scenario_is_a_clear_error() {
    let err = Scenario::load(&scenarios(), "lunar_surface").unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, SimError::UnknownScenario { .. }));
    assert!(
        msg.contains("lunar_surface") && msg.contains("rough"),
        "{msg}"
    );
    assert!(Scenario::load(&scenarios(), "../flat").is_err());
}

#[test]
fn urdf_without_the_configured_wheels_is_a_clear_error() {
    let dir = std::env::temp_dir().join(format!("chiron-sim-hal-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let urdf = dir.join("no_wheels.urdf");
    std::fs::write(
        &urdf,
        r#"<robot name="nowheels">
  <link name="world"/>
  <link name="base"><inertial><mass value="10"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="float" type="floating"><parent link="world"/><child link="base"/></joint>
  <link name="imu_link"/>
  <joint name="imu_joint" type="fixed"><parent link="base"/><child link="imu_link"/></joint>
  <link name="leg"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="hip" type="revolute"><parent link="base"/><child link="leg"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
</robot>"#,
    )
    .unwrap();
    let mut cfg = default_config();
    cfg.urdf = urdf.clone();
    cfg.robot_yaml = None;
    cfg.body_boxes.clear();
    let err = Simulation::new(&cfg, &Scenario::flat(), 0)
        .err()
        .expect("must fail");
    let msg = err.to_string();
    assert!(
        msg.contains("j_wheel_1") && msg.contains("no_wheels.urdf"),
        "{msg}"
    );
    cfg.wheel_joints = vec!["hip".into()];
    let msg = Simulation::new(&cfg, &Scenario::flat(), 0)
        .err()
        .expect("must fail")
        .to_string();
    assert!(msg.contains("wheel_joints"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn malformed_scenario_names_the_file() {
    let dir = std::env::temp_dir().join(format!("chiron-sim-hal-scn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("bad.yaml"),
        "terrain:\n  kind: rough\n  count: 3\n",
    )
    .unwrap();
    let msg = Scenario::load(&dir, "bad").unwrap_err().to_string();
    assert!(msg.contains("bad.yaml"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn backend_fills_state_and_writes_telemetry() {
    use chiron_hal::RobotBackend;
    use chiron_ipc_types::{RobotState, Zeroed, state_flags};
    use chiron_sim_hal::backend::SimRobot;
    use chiron_sim_hal::telemetry::TelemetryWriter;

    let cfg = default_config();
    let sim = Simulation::new(&cfg, &Scenario::flat(), 0).unwrap();
    let sp = sim.homing_setpoints().to_vec();
    let names: Vec<String> = sim.joints().iter().map(|j| j.name().to_string()).collect();
    let path = std::env::temp_dir().join(format!("chiron-sim-hal-tel-{}.csv", std::process::id()));
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let tel = TelemetryWriter::create(&path, &refs).unwrap();
    let mut robot = SimRobot::new(sim, Some(tel));
    for _ in 0..100 {
        robot.advance(&sp, 0.002);
    }
    let mut state = RobotState::zeroed();
    robot.read_state(&mut state);
    assert_eq!(
        state.header.flags,
        state_flags::IMU_VALID | state_flags::GROUND_TRUTH_VALID
    );
    assert!(
        (state.header.hal_time_s - 0.2).abs() < 1e-9,
        "hal time {}",
        state.header.hal_time_s
    );
    let n = robot.joints().len();
    assert!(
        state.joints[..n]
            .iter()
            .all(|j| j.position.is_finite() && j.effort.is_finite())
    );
    // applied_effort: the drive law's torque at the last substep, after the effort clamp;
    // the homing set-points carry the legs' weight, so the knees apply a real torque.
    let knee = names.iter().position(|n| n == "knee_pitch_1").unwrap();
    for (i, j) in state.joints[..n].iter().enumerate() {
        let (q, qd, _) = robot.sim().joint_state(i);
        let expected = chiron_hal::drive::joint_effort(&sp[i], q, qd, robot.joints()[i].effort_max);
        assert_eq!(j.applied_effort, j.effort, "{}", names[i]);
        assert!(j.applied_effort.abs() <= robot.joints()[i].effort_max);
        // The law re-evaluated at the state after the step differs only by one substep's motion.
        assert!(
            (j.applied_effort - expected).abs() < 2.0,
            "{}: {} vs {expected}",
            names[i],
            j.applied_effort
        );
    }
    assert!(
        state.joints[knee].applied_effort.abs() > 5.0,
        "knee carries load"
    );
    let w = state.imu.orientation_xyzw[3];
    assert!(w > 0.99, "IMU orientation {:?}", state.imu.orientation_xyzw);
    assert!(state.ground_truth.in_contact.iter().all(|c| *c == 1));
    assert!(state.ground_truth.base_position[2] > 0.5);
    robot.flush_telemetry().unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with(
        "time_s,base_x,base_y,base_z,roll,pitch,yaw,roll_rate,pitch_rate,fz_1,fz_2,fz_3,fz_4,contact_1,contact_2,contact_3,contact_4,tau_"
    ));
    assert!(header.contains("tau_hip_yaw_1"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 100);
    let cols = header.split(',').count();
    assert!(rows.iter().all(|r| r.split(',').count() == cols));
    std::fs::remove_file(&path).ok();
}

/// The fixed base of §4.1 is a real constraint, not a base that free-falls during each step and
/// is put back: unpowered legs must swing down under gravity relative to the held base (in free
/// fall they would not move), and the base stays where it was locked.
#[test]
fn fixed_base_holds_the_base_and_gravity_acts_on_the_legs() {
    let cfg = default_config();
    let sc = Scenario::load(&repo_root().join("config/experiments/scenarios"), "lifted").unwrap();
    assert!(sc.fixed_base);
    let mut sim = Simulation::new(&cfg, &sc, 1).unwrap();
    let p0 = sim.measure().base_position;
    let off = vec![chiron_ipc_types::JointSetpoint::OFF; sim.joints().len()];
    let knees: Vec<usize> = sim
        .joints()
        .iter()
        .enumerate()
        .filter(|(_, j)| j.name().starts_with("knee_pitch"))
        .map(|(i, _)| i)
        .collect();
    assert_eq!(knees.len(), 4);
    let q0: Vec<f64> = knees.iter().map(|&i| sim.joint_state(i).0).collect();
    let periods = (0.3 / (sim.timestep() * sim.substeps() as f64)).round() as usize;
    for _ in 0..periods {
        sim.step_period(&off);
    }
    let m = sim.measure();
    for (k, &i) in knees.iter().enumerate() {
        let dq = (sim.joint_state(i).0 - q0[k]).abs();
        assert!(
            dq > 0.05,
            "knee {i} moved only {dq} rad in 0.3 s without torque"
        );
    }
    for k in 0..3 {
        assert!(
            (m.base_position[k] - p0[k]).abs() < 1e-3,
            "base moved: {:?} vs {p0:?}",
            m.base_position
        );
    }
    assert!(
        m.imu_accel[2] > 9.0,
        "a held base's IMU reads +g up, got {:?}",
        m.imu_accel
    );
}

/// §5.4.1: with one side (roll) or the front (pitch) on the 0.125 m platform the robot stands
/// under its homing set-points, tilted by the platform, on all four wheels, and does not tip.
#[test]
fn robot_stands_with_one_side_on_the_step_platform() {
    let cfg = default_config();
    for (name, axis) in [("step_roll", 0usize), ("step_pitch", 1usize)] {
        let sc = Scenario::load(&scenarios(), name).unwrap();
        let mut sim = Simulation::new(&cfg, &sc, 1).unwrap();
        let m0 = sim.measure();
        let sp = sim.homing_setpoints().to_vec();
        let periods = (3.0 / (sim.timestep() * sim.substeps() as f64)).round() as usize;
        let mut worst = [0.0f64; 2];
        for _ in 0..periods {
            sim.step_period(&sp);
            let q = sim.measure().base_orientation_xyzw;
            let rpy = rpy_from_quat(&[q[3], q[0], q[1], q[2]]);
            worst[0] = worst[0].max(rpy[0].abs());
            worst[1] = worst[1].max(rpy[1].abs());
        }
        let m = sim.measure();
        let q = m.base_orientation_xyzw;
        let rpy = rpy_from_quat(&[q[3], q[0], q[1], q[2]]);
        eprintln!(
            "{name}: spawn z {:.3}, final rpy {:.3} {:.3}, worst {:.3} {:.3}, contacts {:?}, fz {:?}",
            m0.base_position[2],
            rpy[0],
            rpy[1],
            worst[0],
            worst[1],
            m.in_contact,
            m.contact_force.map(|f| f[2].round())
        );
        // the platform tilts the base by about atan(0.125 / track) on its axis, never more
        // than 0.3 rad on the way; the other axis stays level
        let tilt = rpy[axis].abs();
        assert!(tilt > 0.08 && tilt < 0.3, "{name}: tilt {tilt} rad");
        assert!(worst[axis] < 0.3, "{name}: tipped to {} rad", worst[axis]);
        assert!(rpy[1 - axis].abs() < 0.05, "{name}: rpy {rpy:?}");
        assert!(
            m.in_contact.iter().all(|c| *c),
            "{name}: {:?}",
            m.in_contact
        );
    }
}
