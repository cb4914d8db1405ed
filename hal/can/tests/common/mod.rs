//! Shared helpers: a small in-process bus (virtual drives on a UDP port, the CAN backend as
//! master, [`rig`]) and a runtime-like loop that paces cycles at 2 ms.

#![allow(dead_code)]

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use chiron_can_hal::backend::{CanBackend, master_connector};
use chiron_can_hal::mapping::{CanConfig, ResolvedJoint};
use chiron_can_hal::master::DrivePhase;
use chiron_can_hal::transport::{BusSpec, UdpTransport};
use chiron_can_hal::virtual_drive::{DriveParams, VirtualBus};
use chiron_hal::RobotBackend;
use chiron_hal::drive::safe_setpoint;
use chiron_ipc_types::{JointMode, JointSetpoint, RobotState};

/// Period of the test loop, s.
pub const PERIOD: f64 = 0.002;

/// The YAML text of [`config`].
pub fn config_text(n: usize, addr: SocketAddr, extra: &str) -> String {
    let k = if extra.contains("missed_cycles_limit") {
        ""
    } else {
        "missed_cycles_limit: 5\n"
    };
    let mut text = format!("bus: udp://{addr}\n{k}gather_deadline_us: 1200\n{extra}joints:\n");
    for i in 1..=n {
        text.push_str(&format!(
            "  - {{ name: j{i}, node_id: {i}, counts_per_rad: 100000, rated_torque_nm: 20, effort_max: 80, velocity_max: 10, \
             position_min: -3, position_max: 3, direction: {} , offset_rad: {} }}\n",
            if i % 2 == 0 { -1 } else { 1 },
            0.01 * i as f64
        ));
    }
    text
}

/// A config with `n` drives (nodes 1..=n) on `addr`.
pub fn config(n: usize, addr: SocketAddr, extra: &str) -> (CanConfig, Vec<ResolvedJoint>) {
    let text = config_text(n, addr, extra);
    let cfg = CanConfig::from_yaml(&text, "test.yaml").expect("test config parses");
    let joints = cfg
        .resolve(None, "test.yaml")
        .expect("test config resolves");
    (cfg, joints)
}

/// Binds a device-side UDP transport on a free loopback port.
pub fn device_transport(addr: &str) -> UdpTransport {
    UdpTransport::bind(addr.parse().unwrap()).expect("bind a loopback port")
}

/// SCHED_FIFO priority of the virtual drives' threads: real drives run on their own
/// controllers, so the emulator must not be starved by the rest of a loaded test machine (its
/// late feedback would read as a stale drive). Below the bus thread's default (80).
pub const DRIVES_FIFO: Option<i32> = Some(70);

/// Starts virtual drives for `joints` on `transport`.
pub fn drives(transport: UdpTransport, joints: &[ResolvedJoint]) -> VirtualBus {
    VirtualBus::spawn_rt(
        Box::new(transport),
        joints.iter().cloned().map(DriveParams::for_joint).collect(),
        None,
        DRIVES_FIFO,
    )
}

/// The backend as master on `addr`.
pub fn backend(cfg: &CanConfig, joints: Vec<ResolvedJoint>) -> CanBackend {
    let spec = BusSpec::parse(&cfg.bus).unwrap();
    CanBackend::start(cfg, joints, master_connector(spec)).expect("start the bus thread")
}

/// One bus on a free loopback port: virtual drives ([`drives`]) for the joints of [`config`],
/// the backend as master ([`backend`]) and a [`Loop`] to drive it.
pub struct Rig {
    /// The drives' UDP address (they may be started again on it).
    pub addr: SocketAddr,
    /// The mapping.
    pub cfg: CanConfig,
    /// Its resolved joints.
    pub joints: Vec<ResolvedJoint>,
    /// The virtual drives.
    pub vbus: VirtualBus,
    /// The backend under test.
    pub b: CanBackend,
    /// The cycle loop.
    pub l: Loop,
}

/// Starts a [`Rig`] of `n` drives; `extra` is added to the mapping's YAML (see [`config`]).
pub fn rig(n: usize, extra: &str) -> Rig {
    let dev = device_transport("127.0.0.1:0");
    let addr = dev.local_addr();
    let (cfg, joints) = config(n, addr, extra);
    let vbus = drives(dev, &joints);
    let b = backend(&cfg, joints.clone());
    Rig {
        addr,
        cfg,
        joints,
        vbus,
        b,
        l: Loop::new(),
    }
}

/// [`rig`], then cycles under `targets` until every drive is enabled (at most 5 s).
pub fn enabled_rig(n: usize, extra: &str, targets: &dyn Fn(usize) -> JointSetpoint) -> Rig {
    let mut r = rig(n, extra);
    assert!(
        r.l.until_enabled(&mut r.b, targets, Duration::from_secs(5))
            .is_some(),
        "drives not enabled in 5 s: {:?}",
        r.b.feedback().drives()
    );
    r
}

/// Whether the backend is out of safe mode with every drive of every bus enabled.
pub fn all_enabled(b: &mut CanBackend) -> bool {
    !b.requires_safe_mode()
        && (0..b.bus_count()).all(|k| {
            b.bus_feedback(k)
                .drives()
                .iter()
                .all(|d| d.phase == DrivePhase::Enabled)
        })
}

/// Whether every joint `i` of `s` is within 0.01 rad of `targets[i]`.
pub fn at_targets(s: &RobotState, targets: &[f64]) -> bool {
    targets
        .iter()
        .enumerate()
        .all(|(i, q)| (s.joints[i].position - q).abs() < 0.01)
}

/// A runtime-like loop: read → set-points → advance, paced at 2 ms.
pub struct Loop {
    pub state: RobotState,
    next: Instant,
    pub cycles: u64,
}

impl Loop {
    pub fn new() -> Self {
        // SAFETY: RobotState is plain old data (repr(C) numbers); all-zero is a valid value.
        Loop {
            state: unsafe { std::mem::zeroed() },
            next: Instant::now(),
            cycles: 0,
        }
    }

    /// One cycle; `targets` gives the impedance set-point of each joint (or the safe damping
    /// set-point when the backend asks for safe mode, as the runtime does). Returns whether the
    /// backend required safe mode this cycle.
    pub fn step(&mut self, b: &mut CanBackend, targets: &dyn Fn(usize) -> JointSetpoint) -> bool {
        b.read_state(&mut self.state);
        let safe = b.requires_safe_mode();
        let n = b.joints().len();
        let sps: Vec<JointSetpoint> = (0..n)
            .map(|i| {
                if safe {
                    safe_setpoint(20.0)
                } else {
                    targets(i)
                }
            })
            .collect();
        self.next += Duration::from_secs_f64(PERIOD);
        let now = Instant::now();
        if self.next > now {
            std::thread::sleep(self.next - now);
        } else {
            self.next = now;
        }
        b.advance(&sps, PERIOD);
        self.cycles += 1;
        safe
    }

    /// Runs until `cond` holds (checked after each cycle) or `timeout`; returns the cycles taken.
    pub fn until(
        &mut self,
        b: &mut CanBackend,
        targets: &dyn Fn(usize) -> JointSetpoint,
        timeout: Duration,
        cond: &mut dyn FnMut(&mut CanBackend, &RobotState) -> bool,
    ) -> Option<u64> {
        let start = Instant::now();
        let mut n = 0;
        while start.elapsed() < timeout {
            self.step(b, targets);
            n += 1;
            b.read_state(&mut self.state);
            if cond(b, &self.state) {
                return Some(n);
            }
        }
        None
    }

    /// Runs until [`all_enabled`] holds or `timeout`; returns the cycles taken.
    pub fn until_enabled(
        &mut self,
        b: &mut CanBackend,
        targets: &dyn Fn(usize) -> JointSetpoint,
        timeout: Duration,
    ) -> Option<u64> {
        self.until(b, targets, timeout, &mut |b, _| all_enabled(b))
    }

    /// The positions of the first `n` joints of the last state, rad (for failure messages).
    pub fn positions(&self, n: usize) -> Vec<f64> {
        self.state.joints[..n].iter().map(|j| j.position).collect()
    }
}

/// Joint impedance towards `q_ref`.
pub fn impedance(q_ref: f64, kp: f64, kd: f64) -> JointSetpoint {
    JointSetpoint {
        mode: JointMode::Impedance as u32,
        reserved: 0,
        tau_ff: 0.0,
        q_ref,
        qd_ref: 0.0,
        kp,
        kd,
    }
}
