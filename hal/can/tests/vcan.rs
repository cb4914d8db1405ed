//! SocketCAN end to end on a `vcan` interface (name from `CHIRON_VCAN`, default `vcan0`):
//! virtual drives and the backend on two sockets of the same interface. Where the kernel has
//! no AF_CAN, or the interface does not exist, the test does NOT run: it checks only that
//! opening fails with that explanation and prints the suite's skip marker line
//! `CHIRON SKIPPED TEST: <test>: <why>` straight to the process's stderr (past the harness's
//! capture), which `scripts/test` collects into its closing "N tests skipped" summary.

mod common;

use std::time::Duration;

use chiron_can_hal::backend::CanBackend;
use chiron_can_hal::master::DrivePhase;
use chiron_can_hal::transport::{BusSpec, Role, SocketCanTransport, kernel_has_af_can};
use chiron_can_hal::virtual_drive::{DriveParams, VirtualBus};
use chiron_hal::RobotBackend;
use common::*;

/// Prints the suite's skip marker (see the module documentation) to the process's stderr
/// directly: `std::io::stderr()` is not captured by the test harness, only the print macros are.
fn skipped(test: &str, why: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "\nCHIRON SKIPPED TEST: {test}: {why}");
}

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
            skipped(
                "vcan::drives_enable_over_a_vcan_interface_when_the_kernel_has_one",
                &format!("needs a vcan interface `{name}`: {text}"),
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
