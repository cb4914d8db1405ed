//! The drive-side watchdogs against a real `chiron-can-hal` process: the shipped CENTAURO
//! mapping (10 buses, 37 drives + IMU) with every virtual drive in this process (their own SYNC
//! watchdog off, a 3 N·m load on every joint so holding takes torque) and the HAL as a child
//! process over the UDP frame bus. `kill -9` of the HAL, or SIGSTOP (a stalled bus thread),
//! stops the master's heartbeat; every drive's heartbeat consumer (0x1016, configured by the
//! HAL at start) must then run its abort-connection reaction (0x6007 = 3, quick stop) within
//! the consumer time. Without the consumer configured, the drives keep their torque.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use chiron_can_hal::cia402::State;
use chiron_can_hal::mapping::{CanConfig, model_joints};
use chiron_can_hal::transport::UdpTransport;
use chiron_can_hal::virtual_drive::{DriveEventKind, DriveParams, VirtualBus};

const LOAD_NM: f64 = 3.0;

struct Rig {
    buses: Vec<VirtualBus>,
    hal: Child,
    consumer_ms: u16,
    log: std::path::PathBuf,
}

impl Drop for Rig {
    fn drop(&mut self) {
        let _ = self.hal.kill();
        let _ = self.hal.wait();
    }
}

fn states(r: &Rig) -> Vec<(u8, State, f64)> {
    r.buses.iter().flat_map(|b| b.states()).collect()
}

/// The shipped mapping with `edit` applied to its text; drives in this process, the HAL started.
fn start(name: &str, edit: &dyn Fn(String) -> String) -> Rig {
    let text = edit(chiron_can_hal::mapping::DEFAULT_CONFIG_YAML.to_string());
    let cfg = CanConfig::from_yaml(&text, "test").unwrap();
    let joints = cfg
        .resolve(Some(&model_joints(None).unwrap()), "test")
        .unwrap();
    let imu = cfg.resolve_imu("test").unwrap();
    let file = std::env::temp_dir().join(format!("chiron-can-{name}-{}.yaml", std::process::id()));
    std::fs::write(&file, &text).unwrap();
    let mut args: Vec<String> = vec!["--config".into(), file.display().to_string()];
    let mut buses = Vec::new();
    for (b, _) in cfg.bus_list().iter().enumerate() {
        let dev = UdpTransport::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        args.push("--bus".into());
        args.push(format!("udp://{}", dev.local_addr()));
        let mut params = DriveParams::for_bus(&joints, b);
        for p in &mut params {
            p.load_torque_nm = LOAD_NM;
            assert!(
                p.sync_watchdog.is_none(),
                "the drives' own SYNC watchdog is off"
            );
        }
        // the emulated drives at SCHED_FIFO 60 (below the HAL's bus threads at 80): real
        // drives have their own controllers, and a starved emulator would time out by itself
        buses.push(VirtualBus::spawn_rt(
            Box::new(dev),
            params,
            imu.clone().filter(|i| i.bus == b),
            Some(60),
        ));
    }
    let log = std::env::temp_dir().join(format!("chiron-can-{name}-{}.log", std::process::id()));
    let hal = Command::new(env!("CARGO_BIN_EXE_chiron-can-hal"))
        .args(&args)
        .env(
            "CHIRON_SERVICE_PREFIX",
            format!("h13_{name}_{}", std::process::id()),
        )
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("start chiron-can-hal");
    let r = Rig {
        buses,
        hal,
        consumer_ms: cfg.drive_heartbeat_consumer_ms,
        log,
    };
    let t0 = Instant::now();
    loop {
        let st = states(&r);
        if st.len() == 37 && st.iter().all(|(_, s, _)| *s == State::OperationEnabled) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "drives not enabled: {:?}\nHAL log:\n{}",
            st.iter()
                .filter(|(_, s, _)| *s != State::OperationEnabled)
                .collect::<Vec<_>>(),
            std::fs::read_to_string(&r.log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // let the HAL hold against the load for a moment
    std::thread::sleep(Duration::from_millis(500));
    let st = states(&r);
    let holding = st.iter().filter(|(_, _, tau)| tau.abs() > 0.5).count();
    assert_eq!(
        holding, 37,
        "every drive applies torque against its load: {st:?}"
    );
    r
}

/// Waits for every drive's reaction after `t0`; returns the latencies, ms, of the consumer
/// timeouts and of the ends of the reactions.
fn reactions(r: &Rig, t0: Instant) -> (Vec<f64>, Vec<f64>) {
    let deadline = t0 + Duration::from_secs(3);
    loop {
        let ev: Vec<_> = r.buses.iter().flat_map(|b| b.events()).collect();
        let timeouts: Vec<_> = ev
            .iter()
            .filter(|e| matches!(e.kind, DriveEventKind::HeartbeatTimeout { .. }))
            .collect();
        let done: Vec<_> = ev
            .iter()
            .filter(|e| e.kind == DriveEventKind::ReactionDone)
            .collect();
        assert!(
            ev.iter().all(|e| e.kind != DriveEventKind::SyncTimeout),
            "a SYNC watchdog acted"
        );
        if (timeouts.len() >= 37 && done.len() >= 37) || Instant::now() > deadline {
            assert_eq!(
                timeouts.len(),
                37,
                "drives that saw the heartbeat consumer time out"
            );
            assert_eq!(done.len(), 37, "drives whose reaction ended");
            for e in &timeouts {
                assert_eq!(
                    e.kind,
                    DriveEventKind::HeartbeatTimeout {
                        master: 127,
                        consumer_ms: r.consumer_ms,
                        abort_option: 3
                    }
                );
                assert_eq!(e.state, State::QuickStopActive, "0x6007 = 3: quick stop");
            }
            let ms = |at: Instant| at.duration_since(t0).as_secs_f64() * 1e3;
            return (
                timeouts.iter().map(|e| ms(e.at)).collect(),
                done.iter().map(|e| ms(e.at)).collect(),
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn check_reactions(r: &Rig, t0: Instant, what: &str) {
    let (timeouts, done) = reactions(r, t0);
    let max = |v: &[f64]| v.iter().cloned().fold(0.0, f64::max);
    let min = |v: &[f64]| v.iter().cloned().fold(f64::INFINITY, f64::min);
    eprintln!(
        "{what}: 37 drives: quick stop started {:.1}..{:.1} ms after, ended (switch on disabled) by {:.1} ms; consumer time {} ms",
        min(&timeouts),
        max(&timeouts),
        max(&done),
        r.consumer_ms
    );
    // the consumer timer runs from the last heartbeat before the kill; 5 ms for the
    // emulator's 1 ms tick and scheduling on this shared machine
    assert!(
        max(&timeouts) <= r.consumer_ms as f64 + 5.0,
        "{what}: reaction {:.1} ms after, consumer time {} ms",
        max(&timeouts),
        r.consumer_ms
    );
    std::thread::sleep(Duration::from_millis(50));
    for (node, s, tau) in states(r) {
        assert_eq!(s, State::SwitchOnDisabled, "node {node}");
        assert_eq!(tau, 0.0, "node {node}");
    }
}

#[test]
fn kill_9_of_the_hal_makes_every_drive_quick_stop_within_its_heartbeat_consumer_time() {
    let mut r = start("kill9", &|t| t);
    r.hal.kill().unwrap(); // SIGKILL
    let t0 = Instant::now();
    r.hal.wait().unwrap();
    check_reactions(&r, t0, "kill -9");
}

#[test]
fn a_stopped_hal_process_makes_every_drive_quick_stop_within_its_heartbeat_consumer_time() {
    let r = start("sigstop", &|t| t);
    // SAFETY: plain kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(r.hal.id() as i32, libc::SIGSTOP) }, 0);
    let t0 = Instant::now();
    check_reactions(&r, t0, "SIGSTOP");
}

#[test]
fn without_the_consumer_configured_the_drives_keep_their_torque_when_the_hal_dies() {
    // what the watchdogs are for: the same drives, 0x1016 left off
    let mut r = start("nowatchdog", &|t| {
        t.replace(
            "drive_heartbeat_consumer_ms: 60",
            "drive_heartbeat_consumer_ms: 0",
        )
    });
    r.hal.kill().unwrap();
    r.hal.wait().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let st = states(&r);
    assert!(
        st.iter()
            .all(|(_, s, tau)| *s == State::OperationEnabled && tau.abs() > 0.5),
        "{st:?}"
    );
    assert!(r.buses.iter().all(|b| b.events().is_empty()));
}
