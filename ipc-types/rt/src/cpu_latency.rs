//! A PM QoS request on the CPUs' wake-up latency (`/dev/cpu_dma_latency`), held for as long as
//! the returned value lives.
//!
//! Why: a core that goes idle between two cycles (the daemon sleeps ~1.9 ms of every 2 ms) is
//! put into an idle state by the kernel, and on a virtual machine into a halted vCPU the host
//! may run something else on. The next cycle then starts with cold caches, TLB and branch
//! predictors: `chirond bench cycle --pace-us 2000` on this 2-core VM runs the control cycle at
//! p50 28–41 µs against 14 µs back to back, and 16 µs with this request at 0 µs. A latency
//! request of 0 µs keeps every core in the polling idle state instead (the setting `cyclictest`
//! itself takes unless run with `--laptop`, and that of RT tuning guides); the cost is a core
//! that never sleeps: power on a real computer, a busy vCPU on a virtual one — which a shared
//! host preempts for milliseconds at a time, so the daemon makes the request only when
//! configured to (`watchdog.cpu_dma_latency_us`).
//!
//! The kernel keeps the request while the file is open and drops it when it is closed,
//! including when the process dies: a crashed daemon leaves no setting behind.

use std::fs::File;
use std::io::Write;
use std::path::Path;

/// The PM QoS device of the CPUs' wake-up latency.
pub const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

/// An open latency request; dropping it (or the process ending) removes it.
#[derive(Debug)]
pub struct CpuLatencyRequest {
    _file: File,
    latency_us: u32,
}

impl CpuLatencyRequest {
    /// Asks that no CPU take longer than `latency_us` µs to wake up (0: poll, never sleep)
    /// through [`CPU_DMA_LATENCY`]. Errors when the device cannot be opened or written
    /// (it is root-only unless a udev rule gives it to a group; absent in a sandbox without
    /// it), with the device's path in the message.
    pub fn hold(latency_us: u32) -> std::io::Result<Self> {
        Self::hold_at(Path::new(CPU_DMA_LATENCY), latency_us)
    }

    /// [`CpuLatencyRequest::hold`] on another path (tests).
    pub fn hold_at(path: &Path, latency_us: u32) -> std::io::Result<Self> {
        let with_path =
            |e: std::io::Error| std::io::Error::new(e.kind(), format!("{}: {e}", path.display()));
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(with_path)?;
        // The device takes a binary s32 (a decimal string also works, binary is the ABI).
        let value = i32::try_from(latency_us).unwrap_or(i32::MAX);
        file.write_all(&value.to_ne_bytes()).map_err(with_path)?;
        Ok(CpuLatencyRequest {
            _file: file,
            latency_us,
        })
    }

    /// The requested latency, µs.
    pub fn latency_us(&self) -> u32 {
        self.latency_us
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_request_writes_the_binary_value_and_keeps_the_file_open() {
        let dir = std::env::temp_dir().join(format!("chiron-latency-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cpu_dma_latency");
        std::fs::write(&path, b"").unwrap();
        let req = CpuLatencyRequest::hold_at(&path, 7).unwrap();
        assert_eq!(req.latency_us(), 7);
        assert_eq!(std::fs::read(&path).unwrap(), 7i32.to_ne_bytes());
        drop(req);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_device_is_an_error_that_names_it() {
        let e =
            CpuLatencyRequest::hold_at(Path::new("/nonexistent/cpu_dma_latency"), 0).unwrap_err();
        assert!(
            e.to_string().contains("/nonexistent/cpu_dma_latency"),
            "{e}"
        );
    }
}
