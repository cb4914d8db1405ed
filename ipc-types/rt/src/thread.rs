//! Real-time set-up of the calling thread: SCHED_FIFO priority, CPU affinity, locked memory and
//! a prefaulted stack. Every step that the process may not do is reported, not fatal: the caller
//! logs the returned warnings once and runs on.

/// What the real-time set-up should do.
#[derive(Debug, Clone, Default)]
pub struct RtRequest {
    /// SCHED_FIFO priority 1..=99; `None` keeps SCHED_OTHER.
    pub fifo_priority: Option<i32>,
    /// CPU core to pin the thread to; `None` leaves the affinity alone.
    pub core_id: Option<usize>,
    /// Lock current and future memory (`mlockall`) so page faults never hit the loop.
    pub lock_memory: bool,
    /// Bytes of stack to touch once so later use never faults.
    pub prefault_stack_bytes: usize,
}

/// Applies `req` to the calling thread; returns one human-readable warning per step that failed.
pub fn apply(req: &RtRequest) -> Vec<String> {
    let mut warnings = Vec::new();
    if req.lock_memory {
        // SAFETY: plain syscall with constant flags.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc != 0 {
            warnings.push(format!(
                "mlockall failed ({}; needs CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK); page faults may delay cycles",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(core) = req.core_id {
        let cores = core_affinity::get_core_ids().unwrap_or_default();
        match cores.into_iter().find(|c| c.id == core) {
            Some(c) => {
                if !core_affinity::set_for_current(c) {
                    warnings.push(format!("cannot pin the thread to core {core}"));
                }
            }
            None => warnings.push(format!(
                "core {core} does not exist here; thread not pinned"
            )),
        }
    }
    if let Some(prio) = req.fifo_priority {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: pthread_self is always valid; param is a valid sched_param.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if rc != 0 {
            warnings.push(format!(
                "cannot set SCHED_FIFO priority {prio} ({}; needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {prio}); running with normal scheduling",
                std::io::Error::from_raw_os_error(rc)
            ));
        }
    }
    if req.prefault_stack_bytes > 0 {
        prefault_stack(req.prefault_stack_bytes);
    }
    warnings
}

#[inline(never)]
fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(remaining: usize) {
        let buf = [0u8; CHUNK];
        std::hint::black_box(&buf);
        if remaining > CHUNK {
            touch(remaining - CHUNK);
        }
    }
    touch(bytes);
}

/// The scheduling policy of the calling thread (`libc::SCHED_*`) and its priority.
pub fn current_policy() -> (i32, i32) {
    let mut policy = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: valid out-pointers.
    unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    (policy, param.sched_priority)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_core_is_a_warning_not_a_failure() {
        let w = apply(&RtRequest {
            core_id: Some(10_000),
            prefault_stack_bytes: 64 * 1024,
            ..Default::default()
        });
        assert_eq!(w.len(), 1);
        assert!(w[0].contains("core 10000"));
    }

    #[test]
    fn fifo_priority_is_applied_or_reported() {
        let handle = std::thread::spawn(|| {
            let w = apply(&RtRequest {
                fifo_priority: Some(10),
                ..Default::default()
            });
            let (policy, prio) = current_policy();
            (w, policy, prio)
        });
        let (w, policy, prio) = handle.join().unwrap();
        if w.is_empty() {
            assert_eq!((policy, prio), (libc::SCHED_FIFO, 10));
        } else {
            assert!(w[0].contains("SCHED_FIFO"));
        }
    }
}
