//! Test-only fault injection for the torque path: a NaN burst or a controller error, armed by
//! a test (or by `chirond` when it was started with `CHIRON_FAULT_INJECTION=1`, the gate the
//! daemon checks before it arms anything) and consumed by the control cycle that runs next.
//!
//! Nothing here is armed in normal operation: both counters start at zero and only
//! [`inject_nan`] / [`inject_controller_error`] raise them. Taking a count is one relaxed
//! atomic read per cycle (no lock, no allocation: safe on the RT path).

use std::sync::atomic::{AtomicU32, Ordering};

static NAN_CYCLES: AtomicU32 = AtomicU32::new(0);
static ERROR_CYCLES: AtomicU32 = AtomicU32::new(0);
static TRIP_CYCLES: AtomicU32 = AtomicU32::new(0);

/// Arms a NaN in the torque path for the next `cycles` control cycles.
pub fn inject_nan(cycles: u32) {
    NAN_CYCLES.store(cycles, Ordering::Relaxed);
}

/// Arms a controller error (a failed cycle) for the next `cycles` control cycles.
pub fn inject_controller_error(cycles: u32) {
    ERROR_CYCLES.store(cycles, Ordering::Relaxed);
}

/// Arms a safety trip (what an attitude limit raises) for the next `cycles` control cycles.
pub fn inject_safety_trip(cycles: u32) {
    TRIP_CYCLES.store(cycles, Ordering::Relaxed);
}

/// Consumes one armed safety-trip cycle; `true` when the cycle must trip.
pub fn take_safety_trip() -> bool {
    take(&TRIP_CYCLES)
}

fn take(counter: &AtomicU32) -> bool {
    if counter.load(Ordering::Relaxed) == 0 {
        return false;
    }
    counter
        .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1))
        .is_ok()
}

/// Consumes one armed NaN cycle: when one was armed, the first entry of `tau` (N·m) becomes
/// NaN and `true` is returned.
pub fn corrupt_torque(tau: &mut [f64]) -> bool {
    if take(&NAN_CYCLES) {
        if let Some(t) = tau.first_mut() {
            *t = f64::NAN;
        }
        true
    } else {
        false
    }
}

/// Consumes one armed controller-error cycle; `true` when the cycle must fail.
pub fn take_controller_error() -> bool {
    take(&ERROR_CYCLES)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_armed_burst_corrupts_exactly_that_many_cycles() {
        let mut tau = [1.0, 2.0];
        assert!(!corrupt_torque(&mut tau));
        inject_nan(2);
        assert!(corrupt_torque(&mut tau) && tau[0].is_nan() && tau[1] == 2.0);
        tau[0] = 1.0;
        assert!(corrupt_torque(&mut tau));
        tau[0] = 1.0;
        assert!(!corrupt_torque(&mut tau) && tau[0] == 1.0);
        inject_controller_error(1);
        assert!(take_controller_error());
        assert!(!take_controller_error());
        inject_safety_trip(1);
        assert!(take_safety_trip());
        assert!(!take_safety_trip());
    }
}
