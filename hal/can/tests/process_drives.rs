//! The `chiron-virtual-drives` binary as a separate process on the UDP frame bus, the CAN
//! backend in this process: enabled and homed, the drive process killed (SIGKILL) → safe within
//! K cycles, restarted → recovered; garbage from the process → counted, no fault.

mod common;

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use chiron_can_hal::CanConfig;
use chiron_can_hal::backend::CanBackend;
use chiron_hal::RobotBackend;
use common::*;

const N: usize = 4;

fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn config_file(port: u16) -> std::path::PathBuf {
    let path = std::env::temp_dir().join(format!("chiron-can-process-{port}.yaml"));
    let addr = format!("127.0.0.1:{port}").parse().unwrap();
    std::fs::write(&path, config_text(N, addr, "")).unwrap();
    path
}

fn spawn_drives(port: u16, extra: &[&str]) -> Child {
    let cfg = config_file(port);
    Command::new(env!("CARGO_BIN_EXE_chiron-virtual-drives"))
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--bus",
            &format!("udp://127.0.0.1:{port}"),
        ])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start chiron-virtual-drives")
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn backend_for(port: u16, k: u32) -> (CanConfig, CanBackend) {
    let addr = format!("127.0.0.1:{port}").parse().unwrap();
    let (mut cfg, joints) = config(N, addr, "");
    cfg.missed_cycles_limit = k;
    let b = backend(&cfg, joints);
    (cfg, b)
}

#[test]
fn killed_drive_process_makes_the_hal_safe_and_a_new_one_brings_it_back() {
    let port = free_port();
    let mut child = Kill(spawn_drives(port, &[]));
    let (cfg, mut b) = backend_for(port, 5);
    let k = cfg.missed_cycles_limit as u64;
    let targets = [0.2, -0.3, 0.5, -0.4];
    let home = |i: usize| impedance(targets[i], 300.0, 30.0);
    let mut l = Loop::new();
    assert!(
        l.until_enabled(&mut b, &home, Duration::from_secs(10))
            .is_some(),
        "{:?}",
        b.feedback().drives()
    );
    let reached = l.until(&mut b, &home, Duration::from_secs(5), &mut |_, s| {
        at_targets(s, &targets)
    });
    assert!(reached.is_some(), "not homed: {:?}", l.positions(N));

    child.0.kill().unwrap();
    child.0.wait().unwrap();
    // K counts bus cycles (on a loaded machine the bus thread may coalesce two periods)
    let c0 = b.feedback().cycle;
    l.until(&mut b, &home, Duration::from_secs(2), &mut |b, _| {
        b.requires_safe_mode()
    })
    .expect("never safe");
    let cycles = b.feedback().cycle - c0;
    assert!(cycles <= k + 1, "safe after {cycles} bus cycles, K = {k}");

    let _child2 = Kill(spawn_drives(port, &[]));
    assert!(
        l.until_enabled(&mut b, &home, Duration::from_secs(10))
            .is_some(),
        "{:?}",
        b.feedback().drives()
    );
}

#[test]
fn garbage_from_the_drive_process_is_counted_without_faults() {
    let port = free_port();
    let _child = Kill(spawn_drives(port, &["--garbage-per-s", "400"]));
    // a generous K: this test is about garbage, not about CPU starvation on a loaded machine
    let (_cfg, mut b) = backend_for(port, 50);
    let hold = |_: usize| impedance(0.0, 100.0, 10.0);
    let mut l = Loop::new();
    assert!(
        l.until_enabled(&mut b, &hold, Duration::from_secs(10))
            .is_some()
    );
    let before = b
        .counters()
        .malformed_frames
        .load(std::sync::atomic::Ordering::Relaxed);
    l.until(&mut b, &hold, Duration::from_millis(500), &mut |_, _| false);
    let after = b
        .counters()
        .malformed_frames
        .load(std::sync::atomic::Ordering::Relaxed);
    assert!(
        after - before >= 100,
        "only {} malformed frames counted in 0.5 s at 400/s",
        after - before
    );
    assert!(
        all_enabled(&mut b),
        "garbage disturbed the drives: {:?}",
        b.feedback().drives()
    );
}
