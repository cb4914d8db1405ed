//! Simulation-core tests that need no daemon: the robot loads, stands under joint PD at its
//! homing posture, runs deterministically, and bad input gives clear errors.

use chiron_sim_hal::SimError;
use chiron_sim_hal::config::SimConfig;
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
    eprintln!("z0 {z0:.4} zmin {zmin:.4} zmax {zmax:.4} tilt {tilt:.4} fz {:?}", m.contact_force.map(|f| f[2]));
    // Stands: the base stays within 5 cm of its spawn height and within 3 degrees of level.
    assert!(zmin > z0 - 0.05 && zmax < z0 + 0.02, "base height {zmin}..{zmax}, spawn {z0}");
    assert!(tilt < 3f64.to_radians(), "tilt {tilt} rad");
    // All four wheels carry the weight.
    let total: f64 = m.contact_force.iter().map(|f| f[2]).sum();
    let weight = sim.robot_mass() * 9.81;
    assert!(m.in_contact.iter().all(|c| *c), "contacts {:?}", m.in_contact);
    assert!((total - weight).abs() < 0.05 * weight, "sum fz {total} vs weight {weight}");
    // At rest the IMU reads +g along its z axis.
    assert!((m.imu_accel[2] - 9.81).abs() < 0.3, "imu acc {:?}", m.imu_accel);
}
