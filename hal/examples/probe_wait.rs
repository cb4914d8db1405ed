//! Measures how precisely a timed wait on an iceoryx2 event returns when nothing arrives:
//! iceoryx2's own `timed_wait` against Chiron's `service::wait_event` (ppoll on the fd).
use chiron_ipc_types::service;
use std::time::Duration;
fn main() {
    let node = service::create_node("probe").unwrap();
    let ev = service::event(&node, "probe/ev").unwrap();
    let l = ev.listener_builder().create().unwrap();
    for us in [500u64, 2000, 6000] {
        for (name, precise) in [("iceoryx2 timed_wait", false), ("ppoll wait_event", true)] {
            let mut worst = 0u64;
            let mut sum = 0u64;
            for _ in 0..20 {
                let t = chiron_rt::clock::monotonic_ns();
                if precise {
                    service::wait_event(&l, Duration::from_micros(us));
                } else {
                    let _ = l.timed_wait(|_| {}, Duration::from_micros(us));
                }
                let d = chiron_rt::clock::monotonic_ns() - t;
                worst = worst.max(d);
                sum += d;
            }
            println!(
                "{name:<20} timeout {us:>5} µs: mean {:>6} µs, worst {:>6} µs",
                sum / 20_000,
                worst / 1000
            );
        }
    }
}
