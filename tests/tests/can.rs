//! `chirond` + `chiron-can-hal` + `chiron-virtual-drives` over the UDP frame bus on loopback
//! (this kernel has no SocketCAN), with the shipped 10-bus CENTAURO mapping (37 drives + IMU):
//! homing the joints, losing and regaining the drives, a drive fault, garbage frames, a drive
//! whose TxPDOs stop (stale), and a silent IMU (invalid; impedance_control refused).

/// Buses of the shipped mapping (config/hal/can.yaml).
const BUSES: usize = 10;

use chiron_ipc_types::{HalMode, LoopState, joint_status, state_flags};
use chiron_system_tests::{
    Monitor, Proc, Scratch, bin, chironctl, free_udp_port, prefix_and_dir, repo_root,
    start_tolerant_daemon, write_config,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);

struct Rig {
    prefix: String,
    dir: Scratch,
    bus: Vec<String>,
    mon: Monitor,
    daemon: Proc,
    hal: Proc,
    // last: released after the processes above are gone
    _serial: std::sync::MutexGuard<'static, ()>,
}

/// Every state sample over `d` (the monitor's queue is short: polled every 5 ms).
fn collect_states(mon: &mut Monitor, d: Duration) -> Vec<chiron_ipc_types::RobotState> {
    let mut out = Vec::new();
    mon.states(&mut out);
    out.clear();
    let t0 = Instant::now();
    while t0.elapsed() < d {
        std::thread::sleep(Duration::from_millis(5));
        mon.states(&mut out);
    }
    out
}

/// Waits for a state sample in which every joint is enabled (all 10 buses configured).
fn wait_all_enabled(mon: &mut Monitor, timeout: Duration) {
    let t0 = Instant::now();
    let mut out = Vec::new();
    while t0.elapsed() < timeout {
        out.clear();
        mon.states(&mut out);
        if out.iter().any(|s| {
            let n = s.header.joint_count as usize;
            n == 37
                && s.joints[..n]
                    .iter()
                    .all(|j| j.status & joint_status::ENABLED != 0)
        }) {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("not every joint enabled within {timeout:?}");
}

fn bus_args(bus: &[String]) -> Vec<&str> {
    bus.iter().flat_map(|b| ["--bus", b.as_str()]).collect()
}

/// One rig (37 drives on 10 buses, HAL, daemon) at a time: four at once overload 2 cores.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The shipped CAN configuration (config/hal/can.yaml) with its staleness limits raised from 3
/// (stale) and 5 (lost) cycles to 25 (50 ms), written into `dir`. For tests whose subject is
/// not staleness: on this shared 2-core VM the emulated drives' process stalls for 6-10 ms now
/// and then (CI: a joint flagged stale during homing put the daemon in hold before the test
/// looked). The shipped limits are exercised by the stale-TxPDO test.
fn tolerant_hal_config(dir: &Path) -> PathBuf {
    let shipped = std::fs::read_to_string(repo_root().join("config/hal/can.yaml"))
        .expect("config/hal/can.yaml");
    let raised = shipped
        .replace("stale_cycles: 3 ", "stale_cycles: 25 ")
        .replace("missed_cycles_limit: 5 ", "missed_cycles_limit: 25 ");
    assert_ne!(raised, shipped, "config/hal/can.yaml: limits not found");
    let path = dir.join("can-tolerant.yaml");
    std::fs::write(&path, raised).unwrap();
    path
}

fn rig(name: &str, drive_args: &[&str]) -> (Rig, Proc) {
    rig_with(name, drive_args, false)
}

/// The rig; `tolerant`: the HAL runs [`tolerant_hal_config`].
fn rig_with(name: &str, drive_args: &[&str], tolerant: bool) -> (Rig, Proc) {
    let serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let (prefix, dir) = prefix_and_dir(name);
    let bus: Vec<String> = (0..BUSES)
        .map(|_| format!("udp://127.0.0.1:{}", free_udp_port()))
        .collect();
    let cfg = write_config(
        &dir,
        "plugins:\n  homing: {type: homing, autostart: true, params: {duration: 2.0}}\n  impedance_control: {type: impedance_control, params: {stiffness: low}}\n",
    );
    let mon = Monitor::new(&prefix);
    let mut args = bus_args(&bus);
    // the emulated drives below the HAL's bus threads (SCHED_FIFO 80), above everything else
    args.extend_from_slice(&["--fifo", "60"]);
    args.extend_from_slice(drive_args);
    let drives = Proc::start(
        "drives",
        &bin("chiron-virtual-drives"),
        &args,
        &prefix,
        &[],
        &dir.0,
    );
    let daemon = start_tolerant_daemon(&prefix, &dir, &cfg);
    let mut hal_args = bus_args(&bus);
    hal_args.extend_from_slice(&["--prio", "70"]);
    let tolerant_config = tolerant.then(|| tolerant_hal_config(&dir.0));
    if let Some(c) = &tolerant_config {
        hal_args.extend_from_slice(&["--config", c.to_str().unwrap()]);
    }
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
            _serial: serial,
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
    let (mut r, mut drives) = rig_with("canhome", &[], true);
    r.mon
        .wait_hal("drives enabled, commands applied", 15 * SECOND, |s| {
            s.mode == HalMode::Normal as u32 && s.commands_applied > 100
        });
    r.mon.wait_daemon("homing running", 5 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    // Homing takes 2 s: after 4 s the knees are at their homing angle.
    std::thread::sleep(4 * SECOND);
    let states = collect_states(&mut r.mon, Duration::from_millis(200));
    let s = states.last().expect("state samples");
    let n = s.header.joint_count as usize;
    assert_eq!(n, 37);
    // every drive enabled (and its feedback fresh) in most samples: on this loaded machine a
    // bus cycle may come late and flag a joint stale for a cycle
    let all_enabled = states
        .iter()
        .filter(|s| {
            s.joints[..n]
                .iter()
                .all(|j| j.status & joint_status::ENABLED != 0)
        })
        .count();
    // on a failure: which joints were not enabled in the last sample (HAL order, status
    // bits), and what the HAL says
    let not_enabled: Vec<(usize, u32)> = s.joints[..n]
        .iter()
        .enumerate()
        .filter(|(_, j)| j.status & joint_status::ENABLED == 0)
        .map(|(i, j)| (i, j.status))
        .collect();
    assert!(
        all_enabled * 2 > states.len(),
        "every drive enabled in only {all_enabled} of {} samples; not enabled in the last \
         (joint, status): {not_enabled:?}; HAL status {:?}",
        states.len(),
        r.mon.hal()
    );
    // the IMU node's readings arrive (most cycles: on this loaded machine a bus cycle may miss)
    let states = collect_states(&mut r.mon, Duration::from_millis(200));
    let valid = states
        .iter()
        .filter(|s| s.header.flags & state_flags::IMU_VALID != 0)
        .count();
    assert!(
        valid * 2 > states.len(),
        "IMU valid in {valid} of {} samples",
        states.len()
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

    // The drives vanish: the HAL is safe within its K missed cycles (25 here) plus slack.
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
    // Node 13 is knee_pitch_1 (config/hal/can.yaml); over-current 7 s after start, once every
    // drive of the 10 buses is enabled.
    // The tolerant mapping: this test is about a drive's own fault report, and a clean-clone
    // CI run here saw a whole bus (joints 7-10) flagged lost when the machine stalled the
    // emulated drives past the shipped 5 cycles, before node 13's over-current.
    let (mut r, mut drives) = rig_with(
        "canfault",
        &["--over-current", "13@7000", "--garbage-per-s", "200"],
        true,
    );
    wait_all_enabled(&mut r.mon, 7 * SECOND);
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
    // joint 3 of the mapping is knee_pitch_1 (node 13)
    assert_eq!(faulted, [3], "exactly knee_pitch_1 faulted: {faulted:?}");
    assert_eq!(s.header.hal_mode, HalMode::Safe as u32);
    // The HAL process survived the garbage and the fault.
    assert!(
        r.hal.wait_exit(Duration::from_millis(10)).is_none(),
        "HAL died: {}",
        r.hal.stderr()
    );
    // The HAL's log names the drive, its joint and the fault code the drive reported (0x2310,
    // over-current, = 8976): the counter above says that a fault happened, the log which.
    let log = r.hal.stderr();
    let line = log
        .lines()
        .find(|l| l.contains("drive 13 down"))
        .unwrap_or_else(|| panic!("the HAL did not log node 13 going down:\n{log}"));
    assert!(
        line.contains("DriveFault(8976)") && line.contains("knee_pitch_1"),
        "the HAL's log line names the over-current fault and the joint: {line}"
    );
    r.hal.stop(5 * SECOND);
    drives.stop(5 * SECOND);
    assert_eq!(r.daemon.stop(5 * SECOND), Some(0));
}

#[test]
fn a_drive_whose_txpdos_stop_is_flagged_stale_and_the_hal_goes_safe() {
    // Node 13 is knee_pitch_1 (joint 3 of the mapping); its TxPDOs stop 7 s after start.
    // the drives' clock starts at their spawn, no later than here
    let stop_at = Instant::now() + 7 * SECOND;
    let (mut r, mut drives) = rig("canstale", &["--stop-txpdo", "13@7000"]);
    wait_all_enabled(&mut r.mon, 7 * SECOND);
    // A sample flagged before the TxPDOs stop is a bus cycle late on this loaded machine, not
    // the injected fault: look only after the stop.
    // (+0.3 s: the drives count their 7 s from their own start, a few ms after the spawn)
    while Instant::now() < stop_at + Duration::from_millis(300) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut out = Vec::new();
    r.mon.states(&mut out);
    let t0 = Instant::now();
    loop {
        out.clear();
        r.mon.states(&mut out);
        if out
            .iter()
            .any(|s| s.joints[3].status & joint_status::STALE != 0)
        {
            break;
        }
        assert!(t0.elapsed() < 10 * SECOND, "knee_pitch_1 never stale");
        std::thread::sleep(Duration::from_millis(5));
    }
    let states = collect_states(&mut r.mon, Duration::from_millis(200));
    assert!(states.len() > 20, "{} samples", states.len());
    let n = states[0].header.joint_count as usize;
    let fractions: Vec<usize> = (0..n)
        .map(|j| {
            states
                .iter()
                .filter(|s| s.joints[j].status & joint_status::STALE != 0)
                .count()
        })
        .collect();
    eprintln!(
        "stale samples per joint (of {}): {fractions:?}; statuses of the last: {:?}",
        states.len(),
        states.last().unwrap().joints[..n]
            .iter()
            .map(|j| j.status)
            .collect::<Vec<_>>()
    );
    let log = r.hal.stderr();
    let downs: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("down"))
        .take(12)
        .collect();
    eprintln!("HAL: {downs:#?}");
    // knee_pitch_1 stale in every sample; the others fresh in most (a bus cycle may be late
    // on this loaded machine)
    for j in 0..n {
        let stale = states
            .iter()
            .filter(|s| s.joints[j].status & joint_status::STALE != 0)
            .count();
        if j == 3 {
            assert_eq!(stale, states.len(), "knee_pitch_1 stale in every sample");
            assert!(
                states
                    .iter()
                    .all(|s| s.joints[3].status & joint_status::ENABLED == 0)
            );
        } else {
            assert!(
                stale * 2 < states.len(),
                "joint {j} stale in {stale} samples"
            );
        }
    }
    assert!(
        states
            .iter()
            .all(|s| s.header.hal_mode == HalMode::Safe as u32),
        "the HAL stays safe"
    );
    r.hal.stop(5 * SECOND);
    drives.stop(5 * SECOND);
    assert_eq!(r.daemon.stop(5 * SECOND), Some(0));
}

fn ctl(prefix: &str, args: &[&str]) -> (i32, String) {
    let o = chironctl(prefix, args);
    (o.code, format!("{}{}", o.json, o.stderr))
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
    let states = collect_states(&mut r.mon, Duration::from_millis(200));
    assert!(states.len() > 20, "{} samples", states.len());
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
