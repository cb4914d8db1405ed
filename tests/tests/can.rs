//! `chirond` + `chiron-can-hal` + `chiron-virtual-drives` over the UDP frame bus on loopback
//! (this kernel has no SocketCAN), with the shipped 10-bus CENTAURO mapping (37 drives + IMU):
//! homing the joints, losing and regaining the drives, a drive fault, garbage frames, a drive
//! whose TxPDOs stop (stale), and a silent IMU (invalid; impedance_control refused).

/// Buses of the shipped mapping (config/hal/can.yaml).
const BUSES: usize = 10;

use chiron_ipc_types::{HalMode, LoopState, joint_status, state_flags};
use chiron_system_tests::{Monitor, Proc, Scratch, bin, unique_prefix};
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Rig {
    prefix: String,
    dir: Scratch,
    bus: Vec<String>,
    mon: Monitor,
    daemon: Proc,
    hal: Proc,
}

fn bus_args(bus: &[String]) -> Vec<&str> {
    bus.iter().flat_map(|b| ["--bus", b.as_str()]).collect()
}

fn rig(name: &str, drive_args: &[&str]) -> (Rig, Proc) {
    let prefix = unique_prefix(name);
    let dir = Scratch::new(name);
    let bus: Vec<String> = (0..BUSES)
        .map(|_| format!("udp://127.0.0.1:{}", free_udp_port()))
        .collect();
    let cfg = dir.0.join("chirond.yaml");
    std::fs::write(
        &cfg,
        "plugins:\n  homing: {type: homing, autostart: true, params: {duration: 2.0}}\n  impedance_control: {type: impedance_control, params: {stiffness: low}}\n",
    )
    .unwrap();
    let mon = Monitor::new(&prefix);
    let mut args = bus_args(&bus);
    args.extend_from_slice(drive_args);
    let drives = Proc::start(
        "drives",
        &bin("chiron-virtual-drives"),
        &args,
        &prefix,
        &[],
        &dir.0,
    );
    let daemon = Proc::start(
        "chirond",
        &bin("chirond"),
        &["--config", cfg.to_str().unwrap()],
        &prefix,
        &[],
        &dir.0,
    );
    let mut hal_args = bus_args(&bus);
    hal_args.extend_from_slice(&["--prio", "70"]);
    let hal = Proc::start(
        "can-hal",
        &bin("chiron-can-hal"),
        &hal_args,
        &prefix,
        &[],
        &dir.0,
    );
    (
        Rig {
            prefix,
            dir,
            bus,
            mon,
            daemon,
            hal,
        },
        drives,
    )
}

#[test]
fn the_can_hal_homes_the_robot_and_recovers_when_the_drives_return() {
    let (mut r, mut drives) = rig("canhome", &[]);
    r.mon
        .wait_hal("drives enabled, commands applied", 15 * SECOND, |s| {
            s.mode == HalMode::Normal as u32 && s.commands_applied > 100
        });
    r.mon.wait_daemon("homing running", 5 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    // Homing takes 2 s: after 4 s the knees are at their homing angle.
    std::thread::sleep(4 * SECOND);
    let mut states = Vec::new();
    r.mon.states(&mut states);
    std::thread::sleep(Duration::from_millis(50));
    r.mon.states(&mut states);
    let s = states.last().expect("state samples");
    let n = s.header.joint_count as usize;
    assert_eq!(n, 37);
    let enabled = s.joints[..n]
        .iter()
        .filter(|j| j.status & joint_status::ENABLED != 0)
        .count();
    assert_eq!(enabled, n, "every drive enabled");
    assert_ne!(
        s.header.flags & state_flags::IMU_VALID,
        0,
        "the IMU node's readings arrive"
    );
    // The homing posture of the built-in robot has |q| up to ~1.56 rad (knees): positions moved there.
    let max_q = s.joints[..n]
        .iter()
        .map(|j| j.position.abs())
        .fold(0.0, f64::max);
    assert!(
        max_q > 1.2,
        "joints did not move towards homing (max |q| {max_q})"
    );

    // The drives vanish: the HAL is safe within its K missed cycles (5) plus slack.
    drives.kill9();
    let t0 = Instant::now();
    r.mon
        .wait_hal("safe after the drives vanish", 5 * SECOND, |s| {
            s.mode == HalMode::Safe as u32 || s.drive_faults > 0
        });
    eprintln!("safe {:?} after the drives were killed", t0.elapsed());
    let mut states = Vec::new();
    r.mon.states(&mut states);
    std::thread::sleep(Duration::from_millis(100));
    r.mon.states(&mut states);
    assert!(
        states
            .last()
            .map(|s| s.header.hal_mode == HalMode::Safe as u32)
            .unwrap_or(false)
    );

    // They come back on the same bus: the HAL re-enables them and leaves safe mode.
    let mut drives2 = Proc::start(
        "drives",
        &bin("chiron-virtual-drives"),
        &bus_args(&r.bus),
        &r.prefix,
        &[],
        &r.dir.0,
    );
    let before = r.mon.hal().unwrap().commands_applied;
    r.mon.wait_hal("normal again", 20 * SECOND, |s| {
        s.mode == HalMode::Normal as u32 && s.drive_faults == 0 && s.commands_applied > before + 100
    });
    // No re-engagement without an operator: the drives' loss under homing is a fault, and the
    // daemon keeps holding with the drives back until a request says otherwise.
    let held = r
        .mon
        .wait_daemon("daemon hold after the drives' loss", 2 * SECOND, |s| {
            s.loop_state == LoopState::Hold as u32
        });
    assert_ne!(
        held.plugins[0].state, 1,
        "homing resumed by itself: {held:?}"
    );
    let (code, out) = ctl(&r.prefix, &["reset"]);
    assert_eq!(code, 0, "chironctl reset: {out}");
    r.mon
        .wait_daemon("homing running after the reset", 5 * SECOND, |s| {
            s.plugins[0].state == 1
        });
    r.hal.stop(5 * SECOND);
    drives2.stop(5 * SECOND);
    assert_eq!(r.daemon.stop(5 * SECOND), Some(0));
}

#[test]
fn a_drive_fault_disables_that_joint_puts_the_hal_in_safe_mode_and_garbage_is_counted() {
    // Node 13 is knee_pitch_1 (config/hal/can.yaml); over-current 3 s after start.
    let (mut r, mut drives) = rig(
        "canfault",
        &["--over-current", "13@3000", "--garbage-per-s", "200"],
    );
    r.mon.wait_hal("running", 15 * SECOND, |s| {
        s.mode == HalMode::Normal as u32 && s.commands_applied > 100
    });
    let st = r.mon.wait_hal("fault reported", 10 * SECOND, |s| {
        s.drive_faults >= 1 && s.mode == HalMode::Safe as u32
    });
    assert!(st.malformed_frames > 0, "garbage frames counted: {st:?}");
    let mut states = Vec::new();
    r.mon.states(&mut states);
    std::thread::sleep(Duration::from_millis(100));
    r.mon.states(&mut states);
    let s = states.last().expect("states keep flowing");
    let faulted: Vec<usize> = (0..s.header.joint_count as usize)
        .filter(|&j| s.joints[j].status & joint_status::FAULT != 0)
        .collect();
    assert_eq!(faulted.len(), 1, "exactly one joint faulted: {faulted:?}");
    assert_eq!(s.header.hal_mode, HalMode::Safe as u32);
    // The HAL process survived the garbage and the fault.
    assert!(
        r.hal.wait_exit(Duration::from_millis(10)).is_none(),
        "HAL died: {}",
        r.hal.stderr()
    );
    assert!(r.hal.stderr().to_lowercase().contains("fault") || st.drive_faults >= 1);
    r.hal.stop(5 * SECOND);
    drives.stop(5 * SECOND);
    assert_eq!(r.daemon.stop(5 * SECOND), Some(0));
}

#[test]
fn a_drive_whose_txpdos_stop_is_flagged_stale_and_the_hal_goes_safe() {
    // Node 13 is knee_pitch_1 (joint 3 of the mapping); its TxPDOs stop 4 s after start.
    let (mut r, mut drives) = rig("canstale", &["--stop-txpdo", "13@4000"]);
    r.mon.wait_hal("running", 15 * SECOND, |s| {
        s.mode == HalMode::Normal as u32 && s.commands_applied > 100
    });
    r.mon
        .wait_hal("safe", 10 * SECOND, |s| s.mode == HalMode::Safe as u32);
    let mut states = Vec::new();
    r.mon.states(&mut states);
    std::thread::sleep(Duration::from_millis(100));
    r.mon.states(&mut states);
    let s = states.last().expect("states keep flowing");
    let stale: Vec<usize> = (0..s.header.joint_count as usize)
        .filter(|&j| s.joints[j].status & joint_status::STALE != 0)
        .collect();
    assert_eq!(stale, vec![3], "only knee_pitch_1 is stale");
    assert_eq!(s.joints[3].status & joint_status::ENABLED, 0);
    assert_eq!(s.header.hal_mode, HalMode::Safe as u32);
    r.hal.stop(5 * SECOND);
    drives.stop(5 * SECOND);
    assert_eq!(r.daemon.stop(5 * SECOND), Some(0));
}

fn ctl(prefix: &str, args: &[&str]) -> (i32, String) {
    let out = std::process::Command::new(bin("chironctl"))
        .args(args)
        .env("CHIRON_SERVICE_PREFIX", prefix)
        .output()
        .expect("run chironctl");
    (
        out.status.code().unwrap_or(-1),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

#[test]
fn with_the_imu_node_silent_the_imu_is_invalid_and_impedance_control_refuses_to_start() {
    let (mut r, mut drives) = rig("canimu", &["--no-imu"]);
    r.mon.wait_hal("drives enabled", 15 * SECOND, |s| {
        s.mode == HalMode::Normal as u32 && s.commands_applied > 100
    });
    r.mon.wait_daemon("homing running", 5 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    let mut states = Vec::new();
    r.mon.states(&mut states);
    std::thread::sleep(Duration::from_millis(100));
    r.mon.states(&mut states);
    assert!(states.len() > 10);
    assert!(
        states
            .iter()
            .all(|s| s.header.flags & state_flags::IMU_VALID == 0),
        "IMU flagged valid without an IMU node"
    );
    let (code, out) = ctl(&r.prefix, &["start", "impedance_control"]);
    eprintln!("chironctl start impedance_control: exit {code}: {out}");
    assert_ne!(code, 0, "impedance_control started without an IMU: {out}");
    assert!(out.contains("IMU"), "the refusal names the IMU: {out}");
    std::thread::sleep(Duration::from_millis(200));
    let d = r.mon.daemon().expect("daemon status");
    assert_ne!(d.plugins[1].state, 1, "impedance_control is not running");
    r.hal.stop(5 * SECOND);
    drives.stop(5 * SECOND);
    assert_eq!(r.daemon.stop(5 * SECOND), Some(0));
}
