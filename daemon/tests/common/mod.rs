//! The rig of the daemon's integration tests: the real RT loop over real iceoryx2 ports, with
//! the HAL side (its joint list and states) written by the test.

#![allow(dead_code)] // each test binary uses its own part of the rig

use chiron_daemon::config::DaemonConfig;
use chiron_daemon::daemon::build_plugins;
use chiron_daemon::ports::RtPorts;
use chiron_daemon::robot::RobotDescription;
use chiron_daemon::rt_loop::{LoopConfig, RtChannelEnds, RtChannels, RtLoop};
use chiron_daemon::shared::Shared;
use chiron_ipc_types::hal_ports::HalPorts;
use chiron_ipc_types::{JointInfo, JointList, RobotState, ServiceNames, StateHeader, Zeroed};
use chiron_rt::clock::monotonic_ns;
use std::sync::Arc;

/// The HAL's period in the tests, ns (2 ms, the shipped one).
pub const PERIOD_NS: u64 = 2_000_000;

/// An RT loop and the test's ends of it.
pub struct Rig {
    /// The HAL's ports (the test plays the HAL).
    pub hal: HalPorts,
    /// The RT loop under test.
    pub rt: RtLoop,
    /// The non-RT ends of the loop's rings.
    pub ends: RtChannelEnds,
    /// The robot's joints, in the daemon's order.
    pub joints: Vec<JointInfo>,
    /// Each joint's homing position (rad or m; 0 where the robot file has none).
    pub homing: Vec<f64>,
}

impl Rig {
    /// The RT loop of the daemon config `config_yaml` on the ports of `names` (see
    /// [`test_names`]), its rings of `capacities` (timing, telemetry, requests), nothing
    /// published yet.
    pub fn new(
        names: &ServiceNames,
        config_yaml: &str,
        capacities: (usize, usize, usize),
        loop_cfg: LoopConfig,
        shared: Arc<Shared>,
    ) -> Rig {
        let cfg = DaemonConfig::parse(config_yaml, "test.yaml").unwrap();
        let robot = RobotDescription::load(&cfg).unwrap();
        let plugins = build_plugins(&cfg, &robot).unwrap();
        let hal = HalPorts::open(names, "test-hal").unwrap();
        let rt_ports = RtPorts::open(names).unwrap();
        let (timing, telemetry, requests) = capacities;
        let (channels, ends) = RtChannels::with_capacities(timing, telemetry, requests);
        let joints = robot.joints.clone();
        let homing = robot.homing.iter().map(|h| h.unwrap_or(0.0)).collect();
        let rt = RtLoop::new(rt_ports, robot, plugins, shared, channels, loop_cfg);
        Self {
            hal,
            rt,
            ends,
            joints,
            homing,
        }
    }

    /// A [`resting_state`] with every joint at its homing position.
    pub fn homing_state(&self) -> RobotState {
        let mut state = resting_state();
        for (j, q) in state.joints.iter_mut().zip(&self.homing) {
            j.position = *q;
        }
        state
    }
}

/// Service names unique to the test `test` and this process: `chiron_test_{test}_{pid}`.
pub fn test_names(test: &str) -> ServiceNames {
    ServiceNames::new(&format!("chiron_test_{test}_{}", std::process::id()))
}

/// The joint list a HAL of epoch `hal_epoch` publishes, its joints in the order given.
pub fn joint_list<'a>(
    joints: impl ExactSizeIterator<Item = &'a JointInfo>,
    hal_epoch: u64,
) -> JointList {
    let mut list = JointList::new("test", hal_epoch, PERIOD_NS, &[]);
    list.joint_count = joints.len() as u32;
    for (slot, j) in list.joints.iter_mut().zip(joints) {
        *slot = *j;
    }
    list
}

/// A zeroed state with the IMU at rest: level, measuring gravity (9.81 m/s² up).
pub fn resting_state() -> RobotState {
    let mut state = RobotState::zeroed();
    state.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
    state.imu.linear_acceleration = [0.0, 0.0, 9.81];
    state
}

/// The header of state `sequence` of `joint_count` joints, stamped now, due one period later
/// ([`StateHeader::healthy`]), with state `flags` and HAL time `hal_time_s` (s) of the test's
/// own.
pub fn state_header(
    joint_count: usize,
    hal_epoch: u64,
    sequence: u64,
    flags: u32,
    hal_time_s: f64,
) -> StateHeader {
    let mut header =
        StateHeader::healthy(joint_count, hal_epoch, sequence, monotonic_ns(), PERIOD_NS);
    header.flags = flags;
    header.hal_time_s = hal_time_s;
    header
}
