//! SocketCAN end to end on a `vcan` interface (name from `CHIRON_VCAN`, default `vcan0`):
//! virtual drives and the backend on two sockets of the same interface. Where the kernel has
//! no AF_CAN, or the interface does not exist, the test prints "SKIPPED: no vcan" with the
//! count of SocketCAN tests skipped (straight to stderr, visible without `--nocapture`) and
//! checks only that opening fails with that explanation.

mod common;

use std::time::Duration;

use chiron_can_hal::backend::CanBackend;
use chiron_can_hal::master::DrivePhase;
use chiron_can_hal::transport::{BusSpec, Role, SocketCanTransport, kernel_has_af_can};
use chiron_can_hal::virtual_drive::{DriveParams, VirtualBus};
use chiron_hal::RobotBackend;
use common::*;

#[test]
fn drives_enable_over_a_vcan_interface_when_the_kernel_has_one() {
    let name = std::env::var("CHIRON_VCAN").unwrap_or_else(|_| "vcan0".into());
    let device = match SocketCanTransport::open(&name) {
        Ok(t) => t,
        Err(e) => {
            let text = e.to_string();
            if !kernel_has_af_can() {
                assert!(text.contains("AF_CAN"), "{text}");
            }
            // written to the process's stderr directly (not captured by the test harness), so
            // the run's output shows the skip and the count
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "SKIPPED: no vcan ({name}): {text}\nSKIPPED for lack of vcan: 1 of 1 SocketCAN tests"
            );
            return;
        }
    };
    let (mut cfg, joints) = config(3, "127.0.0.1:1".parse().unwrap(), "");
    cfg.bus = name.clone();
    let _drives = VirtualBus::spawn(
        Box::new(device),
        joints.iter().cloned().map(DriveParams::for_joint).collect(),
    );
    let spec = BusSpec::parse(&name).unwrap();
    let mut b = CanBackend::start(&cfg, joints, Box::new(move || spec.open(Role::Master))).unwrap();
    let mut l = Loop::new();
    let hold = |_: usize| impedance(0.1, 50.0, 5.0);
    let ok = l.until(&mut b, &hold, Duration::from_secs(5), &mut |b, _| {
        !b.requires_safe_mode()
            && b.feedback()
                .drives()
                .iter()
                .all(|d| d.phase == DrivePhase::Enabled)
    });
    assert!(ok.is_some(), "{:?}", b.feedback().drives());
}
