//! Per-period CSV telemetry of the simulated robot (`--telemetry FILE`): one header row, then one
//! row per control period. Columns (SI units, rad): `time_s, base_x, base_y, base_z, roll, pitch,
//! yaw, roll_rate, pitch_rate, fz_1..fz_4, contact_1..contact_4`, then `tau_<joint>` (N·m) per
//! joint, then `yaw_rate` (rad/s, base frame), `fx_i, fy_i` (world x/y contact force on wheel
//! i, N) and `wheel_x_i, wheel_y_i, wheel_z_i` (wheel i's centre, world, m) for i = 1..4. Base pose is world frame (roll/pitch/yaw ZYX), rates are base-frame angular velocity,
//! `fz_i` the world-z contact force on wheel i, N.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::SimError;
use crate::scenario::rpy_from_quat;
use crate::sim::Measurements;

/// A CSV writer with a large buffer (writes reach the file in 1 MiB blocks; rows format without
/// allocating).
pub struct TelemetryWriter {
    out: BufWriter<File>,
    path: PathBuf,
    failed: bool,
}

impl TelemetryWriter {
    /// Creates `path` and writes the header row for `joint_names`.
    pub fn create(path: &Path, joint_names: &[&str]) -> Result<Self, SimError> {
        let file = File::create(path).map_err(|e| SimError::Io(path.to_path_buf(), e))?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        let mut header = String::from(
            "time_s,base_x,base_y,base_z,roll,pitch,yaw,roll_rate,pitch_rate,fz_1,fz_2,fz_3,fz_4,contact_1,contact_2,contact_3,contact_4",
        );
        for n in joint_names {
            header.push_str(",tau_");
            header.push_str(n);
        }
        header.push_str(",yaw_rate");
        for axis in ["fx", "fy"] {
            for i in 1..=4 {
                header.push_str(&format!(",{axis}_{i}"));
            }
        }
        for i in 1..=4 {
            header.push_str(&format!(",wheel_x_{i},wheel_y_{i},wheel_z_{i}"));
        }
        writeln!(out, "{header}").map_err(|e| SimError::Io(path.to_path_buf(), e))?;
        Ok(TelemetryWriter {
            out,
            path: path.to_path_buf(),
            failed: false,
        })
    }

    /// Appends one row. A write error is reported once on stderr and further rows are dropped
    /// (telemetry never stops the simulation).
    pub fn row(&mut self, m: &Measurements, efforts: impl Iterator<Item = f64>) {
        if self.failed {
            return;
        }
        let q = m.base_orientation_xyzw;
        let rpy = rpy_from_quat(&[q[3], q[0], q[1], q[2]]);
        let p = m.base_position;
        let w = m.base_twist_local;
        let f = m.contact_force;
        let c = m.in_contact.map(u8::from);
        let mut r = write!(
            self.out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            m.time_s,
            p[0],
            p[1],
            p[2],
            rpy[0],
            rpy[1],
            rpy[2],
            w[3],
            w[4],
            f[0][2],
            f[1][2],
            f[2][2],
            f[3][2],
            c[0],
            c[1],
            c[2],
            c[3]
        );
        for tau in efforts {
            if r.is_ok() {
                r = write!(self.out, ",{tau}");
            }
        }
        if r.is_ok() {
            r = write!(self.out, ",{}", w[5]);
        }
        for k in 0..2 {
            for fl in &f {
                if r.is_ok() {
                    r = write!(self.out, ",{}", fl[k]);
                }
            }
        }
        for wp in &m.wheel_position {
            if r.is_ok() {
                r = write!(self.out, ",{},{},{}", wp[0], wp[1], wp[2]);
            }
        }
        if r.is_ok() {
            r = writeln!(self.out);
        }
        if let Err(e) = r {
            eprintln!(
                "chiron-sim-hal: telemetry {} stopped: {e}",
                self.path.display()
            );
            self.failed = true;
        }
    }

    /// Flushes buffered rows to the file.
    pub fn flush(&mut self) -> Result<(), SimError> {
        self.out
            .flush()
            .map_err(|e| SimError::Io(self.path.clone(), e))
    }
}

impl Drop for TelemetryWriter {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}
