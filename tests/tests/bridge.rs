//! `chiron-bridge` against an independent ROS 2 (rmw_zenoh) client: PyPI's `eclipse-zenoh`
//! and `rosbags` in `.deps/venv` (scripts/setup-deps.sh), running
//! tools/bridge/py/ros_client.py. A zenoh router (the Python package in router mode) listens
//! on a free loopback port per test. Nothing of the bridge's Rust code is on the client side:
//! keys, hashes, attachments and CDR are checked by what rosbags and zenoh-ext decode.
//!
//! Without the venv every test fails with the command to run (it never passes quietly).

use chiron_ipc_types::{DaemonStatus, LoopState, RobotState};
use chiron_system_tests::witness::{StallWitness, monotonic_ns};
use chiron_system_tests::{
    Monitor, Proc, Scratch, bin, chironctl_ok, free_tcp_port, prefix_and_dir, repo_root, run_ok,
    start_tolerant_daemon, start_tolerant_dummy_hal, start_tolerant_sim_hal, unique_prefix,
    write_config,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);
const JOINT_STATE_KEY_TAIL: &str = "sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e";
const TWIST_KEY_TAIL: &str = "geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a";

fn python() -> PathBuf {
    let p = repo_root().join(".deps/venv/bin/python");
    assert!(
        p.is_file(),
        "{} is missing: run scripts/setup-deps.sh (it creates the venv with eclipse-zenoh and \
         rosbags that the bridge tests use as an independent ROS 2 client)",
        p.display()
    );
    p
}

fn client_script() -> String {
    repo_root()
        .join("tools/bridge/py/ros_client.py")
        .display()
        .to_string()
}

/// Runs the Python client; returns its JSON output (panics with stderr on failure).
fn client<S: AsRef<str> + std::fmt::Debug>(args: &[S]) -> serde_json::Value {
    let out = run_ok(
        std::process::Command::new(python())
            .arg(client_script())
            .args(args.iter().map(AsRef::as_ref)),
        &format!("ros_client.py {args:?} failed"),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim())
        .unwrap_or_else(|e| panic!("ros_client.py {args:?}: not JSON ({e}): {text}"))
}

/// Runs the client in a thread (several listeners at once).
fn client_bg(args: Vec<String>) -> std::thread::JoinHandle<serde_json::Value> {
    std::thread::spawn(move || client(&args))
}

/// The client's `echo` arguments: listen on `key` (a message of ROS type `ty`) for `seconds`.
fn echo_args(router: &Router, key: &str, ty: &str, seconds: &str) -> Vec<String> {
    [
        "echo",
        "--connect",
        &router.endpoint,
        "--key",
        key,
        "--type",
        ty,
        "--seconds",
        seconds,
    ]
    .map(String::from)
    .to_vec()
}

/// The client's `twist` arguments: `vx` m/s forward on `/robot1/cmd_vel` at `rate` Hz for
/// `seconds`.
fn twist_args(router: &Router, rate: &str, seconds: &str, vx: &str) -> Vec<String> {
    let key = format!("0/robot1/cmd_vel/{TWIST_KEY_TAIL}");
    [
        "twist",
        "--connect",
        &router.endpoint,
        "--key",
        &key,
        "--rate",
        rate,
        "--seconds",
        seconds,
        "--vx",
        vx,
    ]
    .map(String::from)
    .to_vec()
}

fn wait_for(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let end = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < end, "timed out after {timeout:?}: {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A zenoh router on a free loopback port (the Python package, router mode).
struct Router {
    proc: Proc,
    endpoint: String,
}

impl Router {
    fn start(dir: &Scratch) -> Router {
        let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port());
        let script = client_script();
        let proc = Proc::start(
            "router",
            &python(),
            &[&script, "router", "--listen", &endpoint],
            "unused",
            &[],
            &dir.0,
        );
        wait_for("the zenoh router is ready", 15 * SECOND, || {
            proc.stdout().contains("router_ready")
        });
        Router { proc, endpoint }
    }
}

impl Drop for Router {
    fn drop(&mut self) {
        self.proc.signal(libc::SIGTERM);
        let _ = self.proc.wait_exit(3 * SECOND);
    }
}

struct BridgeOpts<'a> {
    namespace: &'a str,
    commands: bool,
    joint_states_hz: f64,
}

impl BridgeOpts<'static> {
    /// The bridge of `/robot1`: remote commands on or off, joint states at `joint_states_hz`.
    fn robot1(commands: bool, joint_states_hz: f64) -> Self {
        BridgeOpts {
            namespace: "/robot1",
            commands,
            joint_states_hz,
        }
    }
}

fn start_bridge(dir: &Scratch, prefix: &str, router: &Router, o: &BridgeOpts) -> Proc {
    let cfg = dir
        .0
        .join(format!("bridge-{}.yaml", o.namespace.replace('/', "_")));
    std::fs::write(
        &cfg,
        format!(
            "ros: {{domain_id: 0, namespace: '{}'}}\n\
             zenoh: {{mode: client, connect: ['{}']}}\n\
             topics:\n  joint_states: {{name: joint_states, rate_hz: {}}}\n  imu: {{name: imu, rate_hz: 50}}\n  contact_force: {{name: contact_force, rate_hz: 10}}\n  diagnostics: {{name: diagnostics, rate_hz: 2}}\n\
             commands: {{enabled: {}, deadman_s: 0.5, max_rate_hz: 50, max_linear_mps: 0.5, max_angular_rps: 0.5}}\n",
            o.namespace, router.endpoint, o.joint_states_hz, o.commands
        ),
    )
    .unwrap();
    let b = Proc::start(
        "bridge",
        &bin("chiron-bridge"),
        &["--config", cfg.to_str().unwrap()],
        prefix,
        &[],
        &dir.0,
    );
    wait_for("the bridge is ready", 20 * SECOND, || {
        b.stdout().contains("bridge_ready") || b.stderr().contains("error")
    });
    assert!(
        b.stdout().contains("bridge_ready"),
        "bridge: {}",
        b.stderr()
    );
    b
}

/// The flood test runs alone (write), the others together (read): it asserts that the daemon's
/// deadline misses do not change, which other robots on these two cores would decide instead.
static ISOLATION: std::sync::RwLock<()> = std::sync::RwLock::new(());

/// The daemon as deployed (its RT thread SCHED_FIFO, config/chirond/chirond.yaml), with homing,
/// impedance_control and omnisteering.
fn daemon_config(dir: &Scratch) -> String {
    write_config(
        dir,
        "threads:\n  rt_main: {sched: fifo, prio: 60, period: 0.002}\nplugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, params: {stiffness: low}}\n  omnisteering: {type: omnisteering}\n",
    )
}

/// One robot (chirond and a HAL under its own prefix) and a zenoh router, for one test.
struct Rig {
    prefix: String,
    router: Router,
    d: Proc,
    h: Proc,
    mon: Monitor,
    dir: Scratch,
    /// Held for the whole test, dropped last: shared with the other tests, or alone.
    _isolation: Isolation,
}

/// How a test holds [`ISOLATION`].
enum Isolation {
    /// Beside the other tests.
    Shared(#[allow(dead_code)] std::sync::RwLockReadGuard<'static, ()>),
    /// With no other bridge test running.
    Alone(#[allow(dead_code)] std::sync::RwLockWriteGuard<'static, ()>),
}

impl Rig {
    /// Starts the router and `robot` ([`dummy_robot`] or [`sim_robot`]) under a prefix and
    /// scratch directory named after `name`, beside the other tests.
    fn start(name: &str, robot: fn(&Scratch, &str) -> (Proc, Proc, Monitor)) -> Rig {
        let shared = ISOLATION.read().unwrap_or_else(|p| p.into_inner());
        Rig::start_with(name, robot, Isolation::Shared(shared))
    }

    /// [`Rig::start`] once no other test of this file runs (and none starts until it ends).
    fn start_alone(name: &str, robot: fn(&Scratch, &str) -> (Proc, Proc, Monitor)) -> Rig {
        let alone = ISOLATION.write().unwrap_or_else(|p| p.into_inner());
        Rig::start_with(name, robot, Isolation::Alone(alone))
    }

    fn start_with(
        name: &str,
        robot: fn(&Scratch, &str) -> (Proc, Proc, Monitor),
        isolation: Isolation,
    ) -> Rig {
        let (prefix, dir) = prefix_and_dir(name);
        let router = Router::start(&dir);
        let (d, h, mon) = robot(&dir, &prefix);
        Rig {
            prefix,
            router,
            d,
            h,
            mon,
            dir,
            _isolation: isolation,
        }
    }

    /// A bridge of `/robot1` for this robot ([`BridgeOpts::robot1`]).
    fn bridge(&self, commands: bool, joint_states_hz: f64) -> Proc {
        start_bridge(
            &self.dir,
            &self.prefix,
            &self.router,
            &BridgeOpts::robot1(commands, joint_states_hz),
        )
    }

    /// Stops the HAL, then the daemon, which must exit 0.
    fn stop(mut self) {
        self.h.stop(5 * SECOND);
        assert_eq!(self.d.stop(5 * SECOND), Some(0));
    }
}

/// chirond + the dummy HAL (light: no physics) under `prefix`, running homing.
fn dummy_robot(dir: &Scratch, prefix: &str) -> (Proc, Proc, Monitor) {
    let cfg = daemon_config(dir);
    let mut mon = Monitor::new(prefix);
    let d = start_tolerant_daemon(prefix, dir, &cfg);
    let h = start_tolerant_dummy_hal(prefix, dir, &["--prio", "70"]);
    mon.wait_daemon("homing running", 15 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    (d, h, mon)
}

/// Starts plugin `name` through `/robot1`'s `start_plugin` queryable, which must answer ok.
fn start_plugin(router: &Router, name: &str) {
    let r = query(
        router,
        "robot1",
        "start_plugin",
        &format!(r#"{{"name": "{name}"}}"#),
    );
    assert_eq!(r["ok"], true, "{r}");
}

fn query(router: &Router, namespace: &str, service: &str, body: &str) -> serde_json::Value {
    let key = format!("0/{namespace}/chiron/{service}");
    let v = client(&[
        "query",
        "--connect",
        &router.endpoint,
        "--key",
        &key,
        "--body",
        body,
    ]);
    let replies = v["replies"].as_array().expect("replies");
    assert_eq!(replies.len(), 1, "one answer from one bridge: {v}");
    replies[0].clone()
}

#[test]
fn joint_states_imu_contact_and_diagnostics_reach_a_ros_client_and_tokens_announce_them() {
    let rig = Rig::start("bridge_out", dummy_robot);
    let mut b = rig.bridge(true, 50.0);
    // The hash the test expects is the one rosbags computes (the client's own typestore).
    let hash = client(&["hash", "--type", "sensor_msgs/msg/JointState"]);
    assert!(JOINT_STATE_KEY_TAIL.ends_with(hash["hash"].as_str().unwrap()));
    // The telemetry (contact forces) flows while a controller runs: start impedance_control
    // through the bridge's queryable.
    start_plugin(&rig.router, "impedance_control");

    let listen =
        |key: String, ty: &str, secs: &str| client_bg(echo_args(&rig.router, &key, ty, secs));
    let js = listen(
        format!("0/robot1/joint_states/{JOINT_STATE_KEY_TAIL}"),
        "sensor_msgs/msg/JointState",
        "4",
    );
    let imu = listen(
        "0/robot1/imu/sensor_msgs::msg::dds_::Imu_/RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b".into(),
        "sensor_msgs/msg/Imu",
        "3",
    );
    let wrench = listen(
        "0/robot1/contact_force/*/geometry_msgs::msg::dds_::WrenchStamped_/RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77".into(),
        "geometry_msgs/msg/WrenchStamped",
        "3",
    );
    let diag = listen(
        "0/robot1/diagnostics/diagnostic_msgs::msg::dds_::DiagnosticArray_/RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e".into(),
        "diagnostic_msgs/msg/DiagnosticArray",
        "3",
    );
    let (js, imu, wrench, diag) = (
        js.join().unwrap(),
        imu.join().unwrap(),
        wrench.join().unwrap(),
        diag.join().unwrap(),
    );
    eprintln!("joint_states: {js}");

    // Joint states: decoded by rosbags, at the configured rate, with rmw_zenoh's attachment.
    assert_eq!(js["decode_error_count"], 0, "{js}");
    assert!(js["count"].as_u64().unwrap() >= 100, "{js}");
    let rate = js["rate_hz"].as_f64().unwrap();
    assert!(
        (45.0..=55.0).contains(&rate),
        "joint_states at {rate} Hz, configured 50: {js}"
    );
    assert_eq!(js["attachment_lengths"], serde_json::json!([33]), "{js}");
    assert_eq!(js["missing_attachments"], 0);
    assert_eq!(
        js["seq_steps"],
        serde_json::json!([1]),
        "one publisher, seq +1: {js}"
    );
    assert_eq!(js["gids"].as_array().unwrap().len(), 1);
    let lag = js["source_ts_lag_s"].as_f64().unwrap();
    assert!(
        lag.abs() < 2.0,
        "attachment timestamp is Unix ns: lag {lag}"
    );
    let last = &js["last"];
    let names = last["name"].as_array().unwrap();
    assert!(!names.is_empty(), "{last}");
    assert!(
        names
            .iter()
            .all(|n| !n.as_str().unwrap().starts_with("joint_")),
        "the HAL's joint names, not placeholders: {last}"
    );
    assert_eq!(last["position"].as_array().unwrap().len(), names.len());
    assert_eq!(last["velocity_len"].as_u64().unwrap() as usize, names.len());
    assert_eq!(last["effort_len"].as_u64().unwrap() as usize, names.len());
    assert_eq!(last["frame_id"], "base_link");

    assert_eq!(imu["decode_error_count"], 0, "{imu}");
    assert!(
        imu["count"].as_u64().unwrap() >= 60,
        "imu at 50 Hz for 3 s: {imu}"
    );
    let q: Vec<f64> = imu["last"]["orientation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-6, "a unit quaternion: {imu}");

    assert_eq!(wrench["decode_error_count"], 0, "{wrench}");
    assert_eq!(
        wrench["keys"].as_array().unwrap().len(),
        4,
        "one topic per leg: {wrench}"
    );
    assert!(wrench["count"].as_u64().unwrap() >= 4 * 20, "{wrench}");

    assert_eq!(diag["decode_error_count"], 0, "{diag}");
    assert!(diag["count"].as_u64().unwrap() >= 4, "2 Hz for 3 s: {diag}");
    let st = diag["last"]["status"].as_array().unwrap();
    assert_eq!(st[0]["name"], "chirond");
    assert_eq!(st[0]["values"]["loop_state"], "running", "{diag}");
    assert_eq!(st[0]["values"]["plugin.impedance_control"], "running");
    assert_eq!(st[1]["name"], "hal");
    assert_eq!(st[1]["values"]["mode"], "normal", "{diag}");

    // Liveliness: the node and every endpoint, in rmw_zenoh's format.
    let t = client(&[
        "tokens",
        "--connect",
        &rig.router.endpoint,
        "--min",
        "9",
        "--wait",
        "5",
    ]);
    let tokens: Vec<String> = t["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    eprintln!("tokens: {tokens:#?}");
    let zid = b.json_event("bridge_ready").unwrap()["zid"]
        .as_str()
        .unwrap()
        .to_string();
    let node = format!("@ros2_lv/0/{zid}/0/0/NN/%/%robot1/chiron_bridge");
    assert!(tokens.contains(&node), "{node} in {tokens:?}");
    let has = |kind: &str, topic: &str, tail: &str| {
        tokens.iter().any(|k| {
            k.starts_with(&format!("@ros2_lv/0/{zid}/0/"))
                && k.contains(&format!("/{kind}/%/%robot1/chiron_bridge/{topic}/{tail}/"))
        })
    };
    assert!(
        has("MP", "%robot1%joint_states", JOINT_STATE_KEY_TAIL),
        "{tokens:?}"
    );
    assert!(has("MS", "%robot1%cmd_vel", TWIST_KEY_TAIL), "{tokens:?}");
    assert_eq!(
        tokens.iter().filter(|k| k.contains("/MP/")).count(),
        7,
        "joint_states, imu, 4 contact forces, diagnostics"
    );

    assert_eq!(b.stop(5 * SECOND), Some(0), "{}", b.stderr());
    let exit = b.json_event("bridge_exit").expect("bridge summary");
    eprintln!("bridge: {exit}");
    rig.stop();
}

#[test]
fn queryables_answer_with_the_daemons_reason_and_commands_are_off_unless_enabled() {
    let mut rig = Rig::start("bridge_query", dummy_robot);
    let mut b = rig.bridge(true, 10.0);
    start_plugin(&rig.router, "impedance_control");
    rig.mon
        .wait_daemon("impedance running", 5 * SECOND, |s| s.plugins[1].state == 1);
    // (service, body, None: answered ok | Some(part of the refusal's reason))
    let cases = [
        // the daemon refuses a negative stiffness: the answer carries its reason (the same
        // text chironctl prints, tests/tests/control.rs)
        (
            "set_stiffness",
            r#"{"leg": 2, "stiffness": [-5, 1e4, 500, 2e3, 2e3, 0]}"#,
            Some("stiffness[0]"),
        ),
        (
            "set_stiffness",
            r#"{"leg": 1, "stiffness": [1e4, 1e4, 800, 2e3, 2e3, 0]}"#,
            None,
        ),
        // validated by the bridge like chironctl validates: legs 1..4, plugin names
        (
            "set_stiffness",
            r#"{"leg": 5, "stiffness": [1, 1, 1, 1, 1, 1]}"#,
            Some("leg must be 1..4"),
        ),
        (
            "start_plugin",
            r#"{"name": "no_such_plugin"}"#,
            Some("unknown plugin 'no_such_plugin'"),
        ),
        ("set_attitude", r#"{"enabled": true}"#, None),
        ("stop_plugin", r#"{"name": "impedance_control"}"#, None),
    ];
    for (service, body, refusal) in cases {
        let r = query(&rig.router, "robot1", service, body);
        match refusal {
            None => assert_eq!(r["ok"], true, "{service} {body}: {r}"),
            Some(reason) => {
                assert_eq!(r["ok"], false, "{service} {body}: {r}");
                assert!(
                    r["reason"].as_str().unwrap().contains(reason),
                    "{service} {body}: {r}"
                );
            }
        }
    }
    rig.mon
        .wait_daemon("impedance stopped", 5 * SECOND, |s| s.plugins[1].state == 0);
    assert_eq!(b.stop(5 * SECOND), Some(0), "{}", b.stderr());

    // The same robot behind a bridge whose config leaves remote commands off.
    let mut b = rig.bridge(false, 10.0);
    let r = query(
        &rig.router,
        "robot1",
        "start_plugin",
        r#"{"name": "impedance_control"}"#,
    );
    assert_eq!(r["ok"], false, "{r}");
    assert!(r["reason"].as_str().unwrap().contains("disabled"), "{r}");
    std::thread::sleep(SECOND);
    assert_eq!(
        rig.mon.daemon().unwrap().plugins[1].state,
        0,
        "nothing started"
    );
    assert_eq!(b.stop(5 * SECOND), Some(0));
    let exit = b.json_event("bridge_exit").unwrap();
    assert_eq!(exit["requests_sent"], 0, "{exit}");
    rig.stop();
}

/// Forward speed of the simulated base (base frame, m/s) and the HAL time, from the newest
/// state sample.
fn base_speed(mon: &mut Monitor, buf: &mut Vec<RobotState>) -> Option<(f64, f64)> {
    buf.clear();
    mon.states(buf);
    buf.last()
        .map(|s| (s.ground_truth.base_twist_local[0], s.header.hal_time_s))
}

#[test]
fn a_twist_drives_the_simulated_robot_and_the_deadman_stops_it() {
    let mut rig = Rig::start("bridge_twist", sim_robot);
    let mut b = rig.bridge(true, 10.0);
    start_plugin(&rig.router, "omnisteering");
    let mut buf = Vec::new();
    std::thread::sleep(SECOND);
    let (v0, t0) = base_speed(&mut rig.mon, &mut buf).expect("states flow");
    assert!(v0.abs() < 0.05, "standing still before the Twist: {v0} m/s");
    let wall0 = Instant::now();

    // 0.3 m/s forward at 20 Hz for 4 s.
    let tw = client(&twist_args(&rig.router, "20", "4", "0.3"));
    let last_put_ns = tw["last_put_unix_ns"].as_u64().unwrap();
    let (v_drive, t_drive) = base_speed(&mut rig.mon, &mut buf).unwrap();
    eprintln!("twist: {tw}; base speed at its end {v_drive:.3} m/s");
    assert!(
        v_drive > 0.2,
        "the Twist drives the robot: {v_drive} m/s after 4 s at 0.3 m/s"
    );
    let rtf = (t_drive - t0) / wall0.elapsed().as_secs_f64();
    // Deadman (0.5 s, wall clock) + omnisteering's 0.5 m/s² ramp from 0.3 m/s (0.6 s of HAL
    // time, longer in wall time when the simulator runs slower than real time) + 0.4 s for the
    // base to settle below 0.05 m/s.
    let bound = 0.5 + (0.6 + 0.4) / rtf.min(1.0);
    let stopped_after = loop {
        let since = (chiron_bridge_unix_ns() - last_put_ns) as f64 * 1e-9;
        let (v, _) = base_speed(&mut rig.mon, &mut buf).unwrap_or((f64::NAN, 0.0));
        if v.abs() < 0.05 {
            break since;
        }
        assert!(
            since < bound + 2.0,
            "still at {v} m/s {since:.2} s after the last Twist"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    eprintln!(
        "stopped {stopped_after:.2} s after the last Twist (bound {bound:.2} s, RTF {rtf:.2})"
    );
    assert!(
        stopped_after <= bound,
        "stopped {stopped_after:.2} s after the last Twist; deadman + ramp bound {bound:.2} s"
    );
    assert_eq!(b.stop(5 * SECOND), Some(0), "{}", b.stderr());
    let exit = b.json_event("bridge_exit").unwrap();
    eprintln!("bridge: {exit}");
    assert_eq!(exit["deadman_stops"], 1, "{exit}");
    assert_eq!(exit["drive_refused"], 0, "{exit}");
    rig.stop();
}

fn chiron_bridge_unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

#[test]
fn two_robots_under_two_namespaces_through_one_router() {
    let _shared = ISOLATION.read().unwrap_or_else(|p| p.into_inner());
    let dir = Scratch::new("bridge_fleet");
    let router = Router::start(&dir);
    let p1 = unique_prefix("bridge_fleet1");
    let p2 = unique_prefix("bridge_fleet2");
    let d1 = Scratch::new("bridge_fleet1");
    let d2 = Scratch::new("bridge_fleet2");
    let (mut da, mut ha, _m1) = dummy_robot(&d1, &p1);
    let (mut db, mut hb, _m2) = dummy_robot(&d2, &p2);
    let opts = |ns| BridgeOpts {
        namespace: ns,
        commands: false,
        joint_states_hz: 20.0,
    };
    let mut b1 = start_bridge(&dir, &p1, &router, &opts("/robot1"));
    let mut b2 = start_bridge(&dir, &p2, &router, &opts("/robot2"));
    let js = client(&echo_args(
        &router,
        &format!("0/*/joint_states/{JOINT_STATE_KEY_TAIL}"),
        "sensor_msgs/msg/JointState",
        "3",
    ));
    assert_eq!(js["decode_error_count"], 0, "{js}");
    assert_eq!(
        js["keys"],
        serde_json::json!([
            format!("0/robot1/joint_states/{JOINT_STATE_KEY_TAIL}"),
            format!("0/robot2/joint_states/{JOINT_STATE_KEY_TAIL}")
        ]),
        "{js}"
    );
    assert_eq!(js["gids"].as_array().unwrap().len(), 2, "two publishers");
    assert!(js["count"].as_u64().unwrap() >= 2 * 40, "{js}");
    let t = client(&["tokens", "--connect", &router.endpoint, "--min", "16"]);
    let nodes: Vec<&str> = t["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_str())
        .filter(|k| k.contains("/NN/"))
        .collect();
    assert_eq!(nodes.len(), 2, "{t}");
    assert!(
        nodes
            .iter()
            .any(|k| k.ends_with("/NN/%/%robot1/chiron_bridge"))
    );
    assert!(
        nodes
            .iter()
            .any(|k| k.ends_with("/NN/%/%robot2/chiron_bridge"))
    );
    for b in [&mut b1, &mut b2] {
        assert_eq!(b.stop(5 * SECOND), Some(0), "{}", b.stderr());
    }
    for h in [&mut ha, &mut hb] {
        h.stop(5 * SECOND);
    }
    for d in [&mut da, &mut db] {
        assert_eq!(d.stop(5 * SECOND), Some(0));
    }
}

/// A timeline of the daemon's and the HAL's miss counters (sampled every 20 ms by a thread with
/// its own monitor) beside the test's events: where misses appear, printed with the result.
struct MissTimeline {
    t0: Instant,
    events: std::sync::Arc<std::sync::Mutex<Vec<(f64, String)>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl MissTimeline {
    fn start(prefix: &str) -> MissTimeline {
        let t0 = Instant::now();
        let events = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (ev, st, prefix) = (events.clone(), stop.clone(), prefix.to_string());
        let thread = std::thread::spawn(move || {
            let mut mon = Monitor::new(&prefix);
            let mut last = None;
            while !st.load(std::sync::atomic::Ordering::Relaxed) {
                if let (Some(d), Some(h)) = (mon.daemon(), mon.hal()) {
                    let now = (
                        d.deadline_misses,
                        d.skipped_states,
                        h.missed_commands,
                        h.overruns,
                    );
                    if last.is_some_and(|l| l != now) {
                        ev.lock().unwrap().push((
                            t0.elapsed().as_secs_f64(),
                            format!(
                                "daemon misses {} skipped {} | HAL missed commands {} overruns {} | daemon wake max {:.0} us, state->command max {:.0} us",
                                now.0, now.1, now.2, now.3, d.wake_us[2], d.state_to_command_us[2]
                            ),
                        ));
                    }
                    last = Some(now);
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        MissTimeline {
            t0,
            events,
            stop,
            thread: Some(thread),
        }
    }

    fn mark(&self, what: &str) {
        self.events
            .lock()
            .unwrap()
            .push((self.t0.elapsed().as_secs_f64(), what.to_string()));
    }

    fn print(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let mut ev = self.events.lock().unwrap().clone();
        ev.sort_by(|a, b| a.0.total_cmp(&b.0));
        eprintln!("timeline (s since the bridge started):");
        for (t, e) in ev {
            eprintln!("  {t:7.3}  {e}");
        }
    }
}

/// A fresh daemon status (it publishes about 10 Hz) and when it was read (CLOCK_MONOTONIC ns).
fn misses(mon: &mut Monitor) -> (DaemonStatus, u64) {
    std::thread::sleep(Duration::from_millis(250));
    (mon.daemon().expect("daemon status"), monotonic_ns())
}

/// Asserts that the daemon's deadline misses between two reads are no more than the machine
/// stalls the witness saw in that time explain (a status read can be 350 ms old: the window
/// starts that much before the earlier read). Period 2 ms (the dummy HAL's).
fn misses_explained(
    witness: &StallWitness,
    what: &str,
    a: &(DaemonStatus, u64),
    b: &(DaemonStatus, u64),
) {
    let (from, to) = (a.1.saturating_sub(350_000_000), b.1);
    let explained = witness.explainable_misses(from, to, 2_000_000);
    let n = b.0.deadline_misses - a.0.deadline_misses;
    let stalls = witness.stalls_between(from, to);
    eprintln!("  {what}: {n} deadline misses; stalls seen {stalls:?} explain {explained}");
    assert!(
        n <= explained,
        "{what}: {n} deadline misses, of which the stalls the witness saw explain {explained}: \
         {stalls:?}"
    );
}

/// Misses are counted against a witness of machine stalls (`chiron_system_tests::witness`):
/// this shared VM freezes a virtual CPU for 2-25 ms several times a minute, as often with the
/// bridge idle as flooded (the runs that kept this test ignored before: idle 8, 9 misses in
/// 5 s; flood 5, 3), and a miss inside a stall the witness saw is the machine's. A bridge that
/// blocked the daemon (its request queue, a shared-memory port) makes misses no witness sees.
/// The witness runs above the kernel's softirq threads but not above softirqs run on the way
/// out of an interrupt: loopback network work of the flood that stalls a whole core counts as
/// the machine's too, which is this kernel's (not PREEMPT_RT) and not the bridge process's.
#[test]
fn a_flooded_stalled_or_killed_bridge_changes_nothing_in_the_daemon() {
    // alone: the other tests' robots would load the machine this test measures
    let mut rig = Rig::start_alone("bridge_flood", dummy_robot);
    let witness = StallWitness::start(Duration::from_millis(1));
    assert!(
        witness.real_time,
        "the stall witness needs SCHED_FIFO (root)"
    );
    let mut b = rig.bridge(true, 50.0);
    let mut timeline = MissTimeline::start(&rig.prefix);
    start_plugin(&rig.router, "omnisteering");
    timeline.mark("omnisteering started");
    // A baseline of the same length with the bridge idle: misses the machine's load causes
    // without any help from the bridge (printed with a failure, never subtracted).
    let idle0 = misses(&mut rig.mon);
    std::thread::sleep(5 * SECOND);
    let before = misses(&mut rig.mon);
    let idle_misses = before.0.deadline_misses - idle0.0.deadline_misses;

    // 10 kHz of Twists whose value changes every message, for 5 s.
    let t_flood = Instant::now();
    timeline.mark("flood client starts");
    let mut flood = twist_args(&rig.router, "10000", "5", "0.2");
    flood.push("--vary".into());
    let tw = client(&flood);
    let flood_s = t_flood.elapsed().as_secs_f64();
    timeline.mark("flood client ended");
    eprintln!("flood: {tw}");
    let after_flood = misses(&mut rig.mon);
    assert!(
        tw["rate_hz"].as_f64().unwrap() >= 9000.0,
        "the client reached only {} Hz of the 10 kHz flood",
        tw["rate_hz"]
    );

    // Stall the bridge (SIGSTOP) for 2 s, then kill it.
    timeline.mark("SIGSTOP");
    b.signal(libc::SIGSTOP);
    std::thread::sleep(2 * SECOND);
    timeline.mark("SIGCONT");
    b.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    let after_stall = misses(&mut rig.mon);
    timeline.mark("SIGINT");
    b.signal(libc::SIGINT);
    let code = b.wait_exit(5 * SECOND);
    let exit = b.json_event("bridge_exit").expect("bridge summary");
    eprintln!("bridge after flood: {exit} (exit {code:?})");
    let mut b2 = rig.bridge(true, 50.0);
    timeline.mark("second bridge up, SIGKILL");
    b2.kill9();
    std::thread::sleep(SECOND);
    let after_kill = misses(&mut rig.mon);
    timeline.print();

    eprintln!(
        "deadline misses: {idle_misses} in 5 s with the bridge idle; before {} after flood {} after stall {} after kill {}",
        before.0.deadline_misses,
        after_flood.0.deadline_misses,
        after_stall.0.deadline_misses,
        after_kill.0.deadline_misses
    );
    misses_explained(&witness, "bridge idle", &idle0, &before);
    misses_explained(&witness, "10 kHz flood", &before, &after_flood);
    misses_explained(
        &witness,
        "bridge stopped (SIGSTOP)",
        &after_flood,
        &after_stall,
    );
    misses_explained(
        &witness,
        "bridge stopped and killed",
        &after_stall,
        &after_kill,
    );
    assert_eq!(after_kill.0.loop_state, LoopState::Running as u32);
    assert_eq!(after_kill.0.hold_entries, before.0.hold_entries);
    // The requests into the daemon stay bounded: at most max_rate_hz (50) over the flood, +
    // the stop request and the startup slack.
    let twists = exit["twists_received"].as_u64().unwrap();
    let requests = exit["requests_sent"].as_u64().unwrap();
    assert!(twists > 10_000, "the bridge saw the flood: {exit}");
    let bound = (50.0 * (flood_s + 3.0)) as u64;
    assert!(
        requests <= bound,
        "{requests} requests into chirond during a {flood_s:.1} s flood (bound {bound}): {exit}"
    );
    assert!(
        requests >= 50,
        "the changing values were forwarded, rate-limited: {exit}"
    );
    rig.stop();
}

/// chirond (SCHED_FIFO, omnisteering configured) + `chiron-sim-hal` under `prefix`, running
/// on the simulator.
fn sim_robot(dir: &Scratch, prefix: &str) -> (Proc, Proc, Monitor) {
    let mut mon = Monitor::new(prefix);
    let d = start_tolerant_daemon(prefix, dir, &daemon_config(dir));
    mon.wait_daemon_up();
    let h = start_tolerant_sim_hal(prefix, dir, &["--prio", "70"]);
    mon.wait_running("running on the simulator", 30 * SECOND);
    (d, h, mon)
}

/// omnisteering's `max_linear_acc` (m/s²) in the suspension configuration the daemon loads
/// (config/controllers/suspension.yaml).
fn configured_max_linear_acc() -> f64 {
    let path = repo_root().join("config/controllers/suspension.yaml");
    let text = std::fs::read_to_string(&path).unwrap();
    let block = text
        .split("\nomnisteering:")
        .nth(1)
        .unwrap_or_else(|| panic!("no omnisteering block in {}", path.display()));
    let line = block
        .lines()
        .find(|l| l.trim_start().starts_with("max_linear_acc:"))
        .expect("omnisteering.max_linear_acc");
    line.split(':')
        .nth(1)
        .unwrap()
        .split('#')
        .next()
        .unwrap()
        .trim()
        .parse()
        .unwrap()
}

/// What the test sees of the robot: (HAL sequence, HAL time s, forward base speed m/s) of the
/// states, (sequence, largest |qd_ref| rad/s of any joint: the wheels' commanded speed) of the
/// daemon's commands.
#[derive(Default)]
struct Trace {
    states: Vec<(u64, f64, f64)>,
    commands: Vec<(u64, f64)>,
    sbuf: Vec<RobotState>,
    cbuf: Vec<chiron_ipc_types::JointCommand>,
}

impl Trace {
    fn poll(&mut self, mon: &mut Monitor) {
        self.sbuf.clear();
        mon.states(&mut self.sbuf);
        for s in &self.sbuf {
            self.states.push((
                s.header.sequence,
                s.header.hal_time_s,
                s.ground_truth.base_twist_local[0],
            ));
        }
        self.cbuf.clear();
        mon.commands(&mut self.cbuf);
        for c in &self.cbuf {
            let n = c.header.joint_count as usize;
            let wheel = c.joints[..n]
                .iter()
                .map(|j| j.qd_ref.abs())
                .fold(0.0, f64::max);
            self.commands.push((c.header.sequence, wheel));
        }
    }

    /// HAL time of state `seq` (from the nearest state seen: one period per sequence).
    fn hal_time(&self, seq: u64, period_s: f64) -> f64 {
        let &(s0, t0, _) = self
            .states
            .iter()
            .min_by_key(|(s, _, _)| s.abs_diff(seq))
            .expect("states seen");
        t0 + (seq as f64 - s0 as f64) * period_s
    }
}

/// The Twists drive the robot (> 0.2 m/s, then 0.5 s more), then `cut` (a signal to the
/// bridge) leaves the daemon alone with its expiring drive: the wheel command must reach 0 and
/// the base come to rest within bounds from the configured numbers (HAL time). Returns the
/// times (s of HAL time after the cut).
fn drive_then_cut(
    trace: &mut Trace,
    mon: &mut Monitor,
    what: &str,
    cut: impl FnOnce(),
    (deadman_s, vx, acc, period_s): (f64, f64, f64, f64),
) -> (f64, f64) {
    wait_for(
        "the Twist drives the robot at > 0.2 m/s",
        10 * SECOND,
        || {
            trace.poll(mon);
            trace.states.last().is_some_and(|s| s.2 > 0.2)
        },
    );
    // 0.5 s more at speed: the drive in force is a refreshed one
    let settle = Instant::now() + SECOND / 2;
    while Instant::now() < settle {
        trace.poll(mon);
        std::thread::sleep(Duration::from_millis(2));
    }
    let driving_cmd = trace.commands.last().expect("commands seen").1;
    assert!(
        driving_cmd > 0.9 * vx / 0.124,
        "the wheels (radius 0.124 m) are commanded to roll at {vx} m/s: {driving_cmd} rad/s"
    );

    cut();
    trace.poll(mon);
    let &(kill_seq, t_kill, v_kill) = trace.states.last().expect("states");
    let kill_wall = Instant::now();
    eprintln!(
        "bridge {what} at HAL time {t_kill:.3} s (state {kill_seq}), base at {v_kill:.3} m/s"
    );

    // The daemon brings the drive command to 0 once the validity of the last refresh runs out
    // (at most the deadman after a refresh the daemon applied by the kill, + a request already
    // sent and applied just after it: the control service answers within milliseconds, 20 ms
    // allowed), through omnisteering's ramp (vx / max_linear_acc) + 2 periods of rounding.
    let in_flight_s = 0.02;
    let cmd_bound = deadman_s + in_flight_s + vx / acc + 2.0 * period_s;
    // The simulated base then comes to rest (below 0.05 m/s) within 0.4 s of HAL time (as in
    // the deadman test above).
    let rest_bound = cmd_bound + 0.4;
    let (mut cmd_zero_at, mut rest_at) = (None, None);
    while rest_at.is_none() || cmd_zero_at.is_none() {
        trace.poll(mon);
        if cmd_zero_at.is_none()
            && let Some(&(seq, _)) = trace
                .commands
                .iter()
                .find(|&&(seq, w)| seq > kill_seq && w < 1e-9)
        {
            cmd_zero_at = Some(trace.hal_time(seq, period_s) - t_kill);
        }
        if rest_at.is_none()
            && let Some(&(_, t, _)) = trace
                .states
                .iter()
                .find(|&&(seq, _, v)| seq > kill_seq && v.abs() < 0.05)
        {
            rest_at = Some(t - t_kill);
        }
        let now_hal = trace.states.last().unwrap().1 - t_kill;
        assert!(
            now_hal < rest_bound + 3.0 && kill_wall.elapsed() < 20 * SECOND,
            "{now_hal:.2} s of HAL time after the cut: wheels commanded at {:?} rad/s, base at {:?} m/s",
            trace.commands.last(),
            trace.states.last()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let (cmd_zero_at, rest_at) = (cmd_zero_at.unwrap(), rest_at.unwrap());
    eprintln!(
        "after the bridge was {what} (HAL time): wheel command 0 at +{cmd_zero_at:.3} s (bound {cmd_bound:.3}), \
         base below 0.05 m/s at +{rest_at:.3} s (bound {rest_bound:.3})"
    );
    // The drive did not end before the validity could have run out: the robot drove on with
    // the bridge dead until the daemon's expiry (no earlier stop from anything else).
    assert!(
        cmd_zero_at >= vx / acc - 2.0 * period_s,
        "the wheel command reached 0 only {cmd_zero_at:.3} s after the cut, quicker than the ramp"
    );
    assert!(
        cmd_zero_at <= cmd_bound,
        "wheel command 0 at +{cmd_zero_at:.3} s of HAL time after the cut; bound {cmd_bound:.3} s"
    );
    assert!(
        rest_at <= rest_bound,
        "base at rest at +{rest_at:.3} s of HAL time after the cut; bound {rest_bound:.3} s"
    );
    (cmd_zero_at, rest_at)
}

#[test]
fn a_stopped_or_killed_bridge_cannot_leave_the_robot_driving_the_daemon_expires_its_drive() {
    let mut rig = Rig::start("bridge_kill", sim_robot);
    let mut b = rig.bridge(true, 10.0);
    start_plugin(&rig.router, "omnisteering");
    // The configured numbers the bound comes from: the bridge's deadman (start_bridge's
    // config: the validity of every drive request it sends is at most this), the Twist's
    // speed, omnisteering's acceleration limit, the daemon's period.
    let deadman_s = 0.5;
    let vx = 0.3;
    let acc = configured_max_linear_acc();
    let period_s = 0.002;

    // Twists at 20 Hz for 16 s: they keep coming while the bridge is stopped and after it is gone, so only the daemon
    // can stop the robot.
    let twist = client_bg(twist_args(&rig.router, "20", "16", &vx.to_string()));
    let mut trace = Trace::default();
    let numbers = (deadman_s, vx, acc, period_s);
    // Stopped (SIGSTOP): the daemon stops the robot; continued, the bridge drives it again.
    let stopped = drive_then_cut(
        &mut trace,
        &mut rig.mon,
        "SIGSTOPped",
        || b.signal(libc::SIGSTOP),
        numbers,
    );
    b.signal(libc::SIGCONT);
    // Killed (SIGKILL).
    let killed = drive_then_cut(&mut trace, &mut rig.mon, "SIGKILLed", || b.kill9(), numbers);
    let stop_wall_unix_ns = chiron_bridge_unix_ns();
    eprintln!(
        "stop times after SIGSTOP {stopped:.3?}, after SIGKILL {killed:.3?} (wheel command 0, base at rest; s of HAL time)"
    );

    let tw = twist.join().unwrap();
    eprintln!("twist: {tw}");
    assert!(
        tw["last_put_unix_ns"].as_u64().unwrap() > stop_wall_unix_ns,
        "the Twists were still coming when the robot stopped: {tw}"
    );
    let status = chironctl_ok(&rig.prefix, &["--timeout", "10", "status"]);
    assert_eq!(
        status["drive_expiries"], 2,
        "the daemon's expiry stopped it, after the SIGSTOP and after the SIGKILL: {status}"
    );
    assert_eq!(status["state"], "running", "{status}");
    rig.stop();
}
