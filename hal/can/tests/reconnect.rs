//! A vanished bus socket: the HAL goes safe, retries with exponential back-off (not every
//! cycle), reconnects when the bus is back, and brings the drives back without a restart.

mod common;

use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use chiron_can_hal::CanBackend;
use chiron_can_hal::frame::CanFrame;
use chiron_can_hal::master::{DriveIssue, DrivePhase};
use chiron_can_hal::transport::{RecvStats, Transport, TransportError, UdpTransport};
use chiron_hal::RobotBackend;
use common::*;

struct Flaky {
    inner: UdpTransport,
    broken: Arc<AtomicBool>,
}

fn gone() -> TransportError {
    TransportError::Lost(io::Error::new(
        io::ErrorKind::NotConnected,
        "interface vanished",
    ))
}

impl Transport for Flaky {
    fn send(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        if self.broken.load(Ordering::Relaxed) {
            Err(gone())
        } else {
            self.inner.send(frames)
        }
    }
    fn recv(
        &mut self,
        timeout: Duration,
        out: &mut [CanFrame],
    ) -> Result<RecvStats, TransportError> {
        if self.broken.load(Ordering::Relaxed) {
            Err(gone())
        } else {
            self.inner.recv(timeout, out)
        }
    }
    fn describe(&self) -> String {
        "flaky".into()
    }
}

#[test]
fn lost_socket_goes_safe_backs_off_and_reconnects() {
    let dev = device_transport("127.0.0.1:0");
    let addr: SocketAddr = dev.local_addr();
    let (cfg, joints) = config(
        3,
        addr,
        "reconnect_backoff_min_ms: 10\nreconnect_backoff_max_ms: 80\n",
    );
    let _vbus = drives(dev, &joints);
    let broken = Arc::new(AtomicBool::new(false));
    let attempts = Arc::new(AtomicU64::new(0));
    let (b2, a2) = (broken.clone(), attempts.clone());
    let connector = Box::new(move || -> Result<Box<dyn Transport>, TransportError> {
        a2.fetch_add(1, Ordering::Relaxed);
        if b2.load(Ordering::Relaxed) {
            return Err(gone());
        }
        Ok(Box::new(Flaky {
            inner: UdpTransport::connect(addr)?,
            broken: b2.clone(),
        }))
    });
    let mut b = CanBackend::start(&cfg, joints, connector).unwrap();
    let mut l = Loop::new();
    let hold = |_: usize| impedance(0.0, 30.0, 3.0);
    assert!(
        l.until(&mut b, &hold, Duration::from_secs(5), &mut |b, _| !b
            .requires_safe_mode())
            .is_some()
    );
    assert_eq!(attempts.load(Ordering::Relaxed), 1);

    broken.store(true, Ordering::Relaxed);
    assert!(
        l.until(&mut b, &hold, Duration::from_millis(100), &mut |b, _| b
            .requires_safe_mode())
            .is_some()
    );
    assert!(
        b.feedback()
            .drives()
            .iter()
            .all(|d| d.phase == DrivePhase::Lost && d.issue == DriveIssue::BusLost)
    );
    // 400 ms broken: ~200 cycles but, with back-off 10 → 80 ms, only a handful of attempts
    let t0 = Instant::now();
    let a0 = attempts.load(Ordering::Relaxed);
    while t0.elapsed() < Duration::from_millis(400) {
        l.step(&mut b, &hold);
    }
    let tried = attempts.load(Ordering::Relaxed) - a0;
    assert!(
        (3..=12).contains(&tried),
        "{tried} reconnect attempts in 400 ms"
    );
    assert!(b.counters().bus_errors.load(Ordering::Relaxed) >= tried);

    broken.store(false, Ordering::Relaxed);
    let back = l.until(&mut b, &hold, Duration::from_secs(5), &mut |b, _| {
        !b.requires_safe_mode()
    });
    assert!(back.is_some(), "no recovery: {:?}", b.feedback().drives());
    assert_eq!(b.counters().reconnects.load(Ordering::Relaxed), 1);
}
