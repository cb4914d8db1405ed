//! Every control request the daemon applies is published on `<prefix>/daemon/applied_requests`
//! ([`chiron_ipc_types::AppliedRequest`]) with the state it applied at, so a recording can be
//! replayed request for request at the same cycle: a `chironctl start` scheduled at a HAL time
//! carries the sequence of the first state at that time (whose command is the first the
//! plugin shaped), an immediate `chironctl stop` the sequence of the last state answered
//! before it (the next state's command is the first without the plugin). A refused request is
//! not published.

use chiron_ipc_types::control::request_kind;
use chiron_ipc_types::{AppliedRequest, JointCommand, JointMode, RobotState};
use chiron_system_tests::{
    Monitor, prefix_and_dir, spawn_chironctl, start_tolerant_daemon, start_tolerant_dummy_hal,
    with_args, write_config,
};
use std::collections::HashMap;
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);

/// Every joint commanded in torque mode (what `impedance_control` sends; homing and the
/// hold command joint impedance).
fn all_torque(c: &JointCommand) -> bool {
    c.joints[..c.header.joint_count as usize]
        .iter()
        .all(|sp| sp.mode == JointMode::Torque as u32)
}

struct Streams {
    mon: Monitor,
    applied:
        iceoryx2::port::subscriber::Subscriber<chiron_ipc_types::service::Ipc, AppliedRequest, ()>,
    states: HashMap<u64, RobotState>,
    commands: HashMap<u64, JointCommand>,
    requests: Vec<AppliedRequest>,
    _node: iceoryx2::node::Node<chiron_ipc_types::service::Ipc>,
}

impl Streams {
    fn drain(&mut self) {
        let mut s = Vec::new();
        self.mon.states(&mut s);
        for st in s {
            self.states.insert(st.header.sequence, st);
        }
        let mut c = Vec::new();
        self.mon.commands(&mut c);
        for cmd in c {
            self.commands.insert(cmd.header.sequence, cmd);
        }
        while let Ok(Some(r)) = self.applied.receive() {
            self.requests.push(*r.payload());
        }
    }

    /// Drains the streams while `child` runs (at most 15 s); returns its exit code and stdout.
    fn run(&mut self, child: std::process::Child) -> (i32, String) {
        let end = Instant::now() + 15 * SECOND;
        let mut child = child;
        loop {
            self.drain();
            if let Some(status) = child.try_wait().unwrap() {
                let mut out = String::new();
                use std::io::Read;
                child
                    .stdout
                    .take()
                    .unwrap()
                    .read_to_string(&mut out)
                    .unwrap();
                // the streams of the cycles around the answer
                let settle = Instant::now() + Duration::from_millis(200);
                while Instant::now() < settle {
                    self.drain();
                    std::thread::sleep(Duration::from_micros(300));
                }
                return (status.code().unwrap_or(-1), out);
            }
            assert!(Instant::now() < end, "chironctl did not finish");
            std::thread::sleep(Duration::from_micros(300));
        }
    }
}

/// `chironctl --json --timeout 10 ARGS` in the background.
fn chironctl(prefix: &str, args: &[&str]) -> std::process::Child {
    spawn_chironctl(prefix, &with_args(&["--timeout", "10"], args))
}

#[test]
fn applied_requests_carry_the_sequence_of_the_state_they_applied_at() {
    let (prefix, dir) = prefix_and_dir("applied");
    let cfg = write_config(
        &dir,
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, params: {stiffness: low, stab_control_enable: 0}}\n",
    );
    let mon = Monitor::new(&prefix);
    let names = chiron_ipc_types::ServiceNames::new(&prefix);
    let node = chiron_ipc_types::service::create_node("applied-test").unwrap();
    let applied = chiron_ipc_types::service::applied_requests(&node, &names)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let mut st = Streams {
        mon,
        applied,
        states: HashMap::new(),
        commands: HashMap::new(),
        requests: Vec::new(),
        _node: node,
    };
    let _d = start_tolerant_daemon(&prefix, &dir, &cfg);
    let _h = start_tolerant_dummy_hal(&prefix, &dir, &["--prio", "70"]);
    st.mon
        .wait_daemon("homing running", 10 * SECOND, |s| s.plugins[0].state == 1);
    st.drain();
    let (&newest, state) = st
        .states
        .iter()
        .max_by_key(|(k, _)| **k)
        .expect("states flow");
    let period = state.header.period_ns as f64 * 1e-9;
    let at = state.header.hal_time_s + 1.0;
    let _ = newest;

    // A refused request is not published.
    let (code, _) = st.run(chironctl(&prefix, &["start", "no_such_plugin"]));
    assert_ne!(code, 0);
    assert!(st.requests.is_empty(), "{:?}", st.requests.len());

    // Scheduled: applied in the cycle of the first state at its HAL time.
    let (code, out) = st.run(chironctl(
        &prefix,
        &["--at", &format!("{at}"), "start", "impedance_control"],
    ));
    assert_eq!(code, 0, "{out}");
    assert_eq!(st.requests.len(), 1, "one applied request published");
    let r = st.requests[0];
    assert_eq!(r.request.kind, request_kind::START_PLUGIN);
    assert_eq!(r.request.name(), "impedance_control");
    assert_eq!(r.in_cycle, 1, "applied before that state's plugins ran");
    let s = st
        .states
        .get(&r.state_sequence)
        .unwrap_or_else(|| panic!("state {} not seen by the monitor", r.state_sequence));
    assert_eq!(s.header.hal_epoch, r.hal_epoch);
    assert_eq!(s.header.hal_time_s, r.applied_at_s);
    assert!(
        s.header.hal_time_s >= at - 0.25 * period,
        "state {} at {} s is before the request's time {at} s",
        r.state_sequence,
        s.header.hal_time_s
    );
    let prev = &st.states[&(r.state_sequence - 1)];
    assert!(
        prev.header.hal_time_s < at - 0.25 * period,
        "the state before ({} s) was already at {at} s",
        prev.header.hal_time_s
    );
    assert!(
        all_torque(&st.commands[&r.state_sequence]),
        "the command answering state {} is the first impedance_control shaped",
        r.state_sequence
    );
    assert!(!all_torque(&st.commands[&(r.state_sequence - 1)]));

    // Immediate: applied between cycles, after the state it names was answered.
    let (code, out) = st.run(chironctl(&prefix, &["stop", "impedance_control"]));
    assert_eq!(code, 0, "{out}");
    assert_eq!(st.requests.len(), 2, "one more applied request");
    let r = st.requests[1];
    assert_eq!(r.request.kind, request_kind::STOP_PLUGIN);
    assert_eq!(r.in_cycle, 0);
    assert_eq!(
        st.states[&r.state_sequence].header.hal_time_s,
        r.applied_at_s
    );
    assert!(
        all_torque(&st.commands[&r.state_sequence]),
        "state {} was answered before the stop",
        r.state_sequence
    );
    let next = st
        .commands
        .keys()
        .copied()
        .filter(|&k| k > r.state_sequence)
        .min()
        .expect("commands after the stop");
    assert!(
        !all_torque(&st.commands[&next]),
        "the next command ({next}) is homing's, without impedance_control"
    );
}
