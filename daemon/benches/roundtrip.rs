//! Round-trip latency HAL → daemon → HAL, with baselines, printed as histograms.
//!
//! `cargo bench -p chiron-daemon --bench roundtrip -- [--count N] [--json]`
//!
//! This process plays the HAL: it publishes a state sample and waits for the answer. The peer is
//! another process in every variant:
//! * `iceoryx2`: the real `chirond` with no plugin (the idle command: a trivial plugin), state
//!   and command through iceoryx2 shared memory, woken by iceoryx2 events;
//! * `uds-raw`: this binary as an echo peer over a Unix datagram socket, the same bytes;
//! * `uds-json`: the same with JSON payloads (joint arrays), what the CENTAURO lab's MuJoCo
//!   bridge exchanges.
//!
//! Each variant runs (a) back to back, as fast as possible, and (b) paced at 2 ms.

use chiron_ipc_types::defaults::{DEFAULT_URDF, DEFAULT_URDF_ORIGIN};
use chiron_ipc_types::hal_ports::HalPorts;
use chiron_ipc_types::{
    JointCommand, JointList, MAX_JOINTS, RobotState, SCHEMA_VERSION, ServiceNames, Zeroed,
    random_id,
};
use chiron_rt::clock::{monotonic_ns, sleep_until};
use chiron_rt::thread::{RtRequest, apply};
use hdrhistogram::Histogram;
use std::os::unix::net::UnixDatagram;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// The built-in robot's actuated joints (model order: the daemon maps a HAL's joints by name),
/// as this HAL stand-in announces them.
fn builtin_joints() -> Vec<chiron_ipc_types::JointInfo> {
    let model = chiron_model::Model::from_urdf_str(
        DEFAULT_URDF,
        DEFAULT_URDF_ORIGIN,
        &chiron_model::LoadOptions::default(),
    )
    .expect("the built-in URDF loads");
    chiron_daemon::robot::model_joints(&model).expect("the built-in robot fits the messages")
}

fn as_bytes<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: T is a repr(C) plain-old-data message; reading its bytes is always valid.
    unsafe { std::slice::from_raw_parts(v as *const T as *const u8, std::mem::size_of::<T>()) }
}

fn from_bytes<T: Copy + Zeroed>(b: &[u8]) -> T {
    let mut v = T::zeroed();
    let n = b.len().min(std::mem::size_of::<T>());
    // SAFETY: copying at most size_of::<T>() bytes into a POD value of type T.
    unsafe { std::ptr::copy_nonoverlapping(b.as_ptr(), &mut v as *mut T as *mut u8, n) };
    v
}

fn state_json(s: &RobotState, n: usize) -> String {
    let j = &s.joints[..n];
    serde_json::json!({
        "seq": s.header.sequence,
        "stamp": s.header.stamp_ns,
        "q": j.iter().map(|x| x.position).collect::<Vec<_>>(),
        "qd": j.iter().map(|x| x.velocity).collect::<Vec<_>>(),
        "tau": j.iter().map(|x| x.effort).collect::<Vec<_>>(),
        "imu": {"quat": s.imu.orientation_xyzw, "gyro": s.imu.angular_velocity, "acc": s.imu.linear_acceleration},
    })
    .to_string()
}

/// Echo peer for the socket baselines: answers each state with a command (damping) for it.
fn peer(mode: &str, path: &str) {
    let _ = apply(&RtRequest {
        fifo_priority: Some(60),
        lock_memory: true,
        ..Default::default()
    });
    let _ = std::fs::remove_file(path);
    let sock = UnixDatagram::bind(path).expect("peer bind");
    let mut buf = vec![0u8; 65536];
    loop {
        let Ok((len, from)) = sock.recv_from(&mut buf) else {
            return;
        };
        let Some(reply_to) = from.as_pathname() else {
            continue;
        };
        if mode == "raw" {
            let s: RobotState = from_bytes(&buf[..len]);
            let mut c = JointCommand::zeroed();
            c.header.sequence = s.header.sequence;
            c.header.joint_count = s.header.joint_count;
            for sp in &mut c.joints[..s.header.joint_count as usize] {
                sp.kd = 20.0;
                sp.mode = 2;
            }
            c.header.stamp_ns = monotonic_ns();
            let _ = sock.send_to(as_bytes(&c), reply_to);
        } else {
            let v: serde_json::Value = match serde_json::from_slice(&buf[..len]) {
                Ok(v) => v,
                Err(_) => continue,
            };
            let n = v["q"].as_array().map(|a| a.len()).unwrap_or(0);
            let reply = serde_json::json!({
                "seq": v["seq"], "stamp": monotonic_ns(),
                "mode": vec![2; n], "tau_ff": vec![0.0; n], "q_ref": v["q"], "qd_ref": vec![0.0; n],
                "kp": vec![0.0; n], "kd": vec![20.0; n],
            })
            .to_string();
            let _ = sock.send_to(reply.as_bytes(), reply_to);
        }
    }
}

struct Variant {
    name: String,
    hist: Histogram<u64>,
}

fn record(h: &mut Histogram<u64>, ns: u64) {
    h.saturating_record((ns / 100).max(1));
}

fn pct(h: &Histogram<u64>, q: f64) -> f64 {
    h.value_at_quantile(q) as f64 / 10.0
}

fn run_socket(mode: &str, count: usize, paced: bool, joints: usize) -> Histogram<u64> {
    let dir = std::env::temp_dir();
    let peer_path = dir.join(format!(
        "chiron-bench-peer-{}-{mode}.sock",
        std::process::id()
    ));
    let me_path = dir.join(format!(
        "chiron-bench-hal-{}-{mode}.sock",
        std::process::id()
    ));
    let _ = std::fs::remove_file(&me_path);
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--peer", mode, peer_path.to_str().unwrap()])
        .stdout(Stdio::null())
        .spawn()
        .expect("spawn peer");
    let sock = UnixDatagram::bind(&me_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    while !peer_path.exists() {
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut state = RobotState::zeroed();
    state.header.joint_count = joints as u32;
    let mut buf = vec![0u8; 65536];
    let mut h = Histogram::new_with_bounds(1, 100_000_000, 3).unwrap();
    let mut next = monotonic_ns();
    for i in 0..count + 100 {
        if paced {
            next += 2_000_000;
            sleep_until(next);
        }
        state.header.sequence = i as u64 + 1;
        let t0 = monotonic_ns();
        state.header.stamp_ns = t0;
        let sent = if mode == "raw" {
            sock.send_to(as_bytes(&state), &peer_path)
        } else {
            sock.send_to(state_json(&state, joints).as_bytes(), &peer_path)
        };
        if sent.is_err() || sock.recv(&mut buf).is_err() {
            continue;
        }
        if i >= 100 {
            record(&mut h, monotonic_ns() - t0);
        }
    }
    kill(&mut child);
    let _ = std::fs::remove_file(&me_path);
    let _ = std::fs::remove_file(&peer_path);
    h
}

fn kill(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

fn run_iceoryx2(count: usize, paced: bool) -> Histogram<u64> {
    let prefix = format!("chiron_bench_{}_{}", std::process::id(), paced as u8);
    let names = ServiceNames::new(&prefix);
    let dir = std::env::temp_dir().join(format!("chiron-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("bench.yaml");
    std::fs::write(&cfg, "plugins: {}\n").unwrap();
    let ports = HalPorts::open(&names, "chiron-bench-hal").expect("HAL ports");
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_chirond"))
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--service-prefix",
            &prefix,
        ])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn chirond");
    let joints = builtin_joints();
    let epoch = random_id();
    let list = JointList::new("bench", epoch, 2_000_000, &joints);
    let mut state = RobotState::zeroed();
    state.header.schema_version = SCHEMA_VERSION;
    state.header.joint_count = joints.len() as u32;
    state.header.hal_epoch = epoch;
    state.header.period_ns = 2_000_000;
    state.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
    let mut h = Histogram::new_with_bounds(1, 100_000_000, 3).unwrap();
    // Warm-up until the daemon answers.
    let mut seq = 0u64;
    let mut answered = 0usize;
    let mut next = monotonic_ns();
    let end = monotonic_ns() + 20_000_000_000;
    while answered < count + 200 && monotonic_ns() < end {
        if paced || answered < 200 {
            next += 2_000_000;
            sleep_until(next);
        }
        ports.publish_joints(&list);
        seq += 1;
        let t0 = monotonic_ns();
        state.header.sequence = seq;
        state.header.stamp_ns = t0;
        state.header.deadline_ns = t0 + 2_000_000;
        ports.publish_state(&state);
        let give_up = t0 + 10_000_000;
        let mut got = false;
        while !got && monotonic_ns() < give_up {
            ports.wait_command_event(Duration::from_millis(2));
            ports.drain_commands(|c| got |= c.header.sequence == seq);
        }
        if got {
            answered += 1;
            if answered > 200 {
                record(&mut h, monotonic_ns() - t0);
            }
        }
    }
    // SAFETY: signal our own child.
    unsafe { libc::kill(daemon.id() as i32, libc::SIGINT) };
    let _ = daemon.wait();
    drop(ports);
    let _ = std::fs::remove_dir_all(&dir);
    h
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--peer") {
        peer(&args[i + 1], &args[i + 2]);
        return;
    }
    let json = args.iter().any(|a| a == "--json");
    let count = args
        .iter()
        .position(|a| a == "--count")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(3000usize);
    let warnings = apply(&RtRequest {
        fifo_priority: Some(70),
        lock_memory: true,
        prefault_stack_bytes: 256 * 1024,
        ..Default::default()
    });
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    let joints = builtin_joints().len().min(MAX_JOINTS);
    let mut variants = Vec::new();
    for paced in [false, true] {
        let tag = if paced {
            "paced 2 ms"
        } else {
            "as fast as possible"
        };
        variants.push(Variant {
            name: format!("iceoryx2 chirond, {tag}"),
            hist: run_iceoryx2(count, paced),
        });
        variants.push(Variant {
            name: format!("unix datagram raw, {tag}"),
            hist: run_socket("raw", count, paced, joints),
        });
        variants.push(Variant {
            name: format!("unix datagram JSON, {tag}"),
            hist: run_socket("json", count, paced, joints),
        });
    }
    if json {
        let rows: Vec<_> = variants
            .iter()
            .map(|v| {
                serde_json::json!({"variant": v.name, "count": v.hist.len(), "p50_us": pct(&v.hist, 0.5), "p90_us": pct(&v.hist, 0.9),
                    "p99_us": pct(&v.hist, 0.99), "p99_9_us": pct(&v.hist, 0.999), "max_us": v.hist.max() as f64 / 10.0})
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&rows).unwrap());
    } else {
        println!(
            "round trip HAL -> peer -> HAL, µs ({} state bytes, {} command bytes, {joints} joints)",
            std::mem::size_of::<RobotState>(),
            std::mem::size_of::<JointCommand>()
        );
        println!(
            "{:<42} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8}",
            "variant", "count", "p50", "p90", "p99", "p99.9", "max"
        );
        for v in &variants {
            println!(
                "{:<42} {:>6} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
                v.name,
                v.hist.len(),
                pct(&v.hist, 0.5),
                pct(&v.hist, 0.9),
                pct(&v.hist, 0.99),
                pct(&v.hist, 0.999),
                v.hist.max() as f64 / 10.0
            );
        }
    }
}
