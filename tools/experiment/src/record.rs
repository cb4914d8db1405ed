//! What one run records: the simulator's ground-truth CSV (`chiron-sim-hal --telemetry`) and
//! the daemon's per-cycle `Telemetry` stream, as columns of plain vectors.

use std::io::Write;
use std::path::Path;

/// The simulator's per-period ground truth (world frame; angles rad, rates rad/s base frame,
/// forces N world z), read from its telemetry CSV.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimTrace {
    /// Simulation time, s.
    pub time_s: Vec<f64>,
    /// Base position x, m (world).
    pub base_x: Vec<f64>,
    /// Base position y, m (world).
    pub base_y: Vec<f64>,
    /// Base position z, m (world).
    pub base_z: Vec<f64>,
    /// Base roll, rad (ZYX, world).
    pub roll: Vec<f64>,
    /// Base pitch, rad (ZYX, world).
    pub pitch: Vec<f64>,
    /// Base angular velocity about its x axis, rad/s (base frame).
    pub roll_rate: Vec<f64>,
    /// Base angular velocity about its y axis, rad/s (base frame).
    pub pitch_rate: Vec<f64>,
    /// Vertical contact force on wheels 1..4, N (world z).
    pub fz: [Vec<f64>; 4],
}

/// The columns [`SimTrace`] reads, in its field order.
pub const SIM_COLUMNS: [&str; 12] = [
    "time_s",
    "base_x",
    "base_z",
    "roll",
    "pitch",
    "roll_rate",
    "pitch_rate",
    "fz_1",
    "fz_2",
    "fz_3",
    "fz_4",
    "base_y",
];

impl SimTrace {
    /// Parses a `chiron-sim-hal --telemetry` CSV. A missing column or a bad number is an error
    /// naming the file, the line and the column. A last line cut short (the simulator was
    /// killed mid-write) is dropped.
    pub fn parse(path: &Path, text: &str) -> anyhow::Result<SimTrace> {
        let mut lines = text.lines();
        let header = lines.next().ok_or_else(|| {
            anyhow::anyhow!("{}: empty telemetry file (no header)", path.display())
        })?;
        let cols: Vec<&str> = header.split(',').map(str::trim).collect();
        let mut idx = [0usize; SIM_COLUMNS.len()];
        for (k, name) in SIM_COLUMNS.iter().enumerate() {
            idx[k] = cols.iter().position(|c| c == name).ok_or_else(|| {
                anyhow::anyhow!("{}:1: header has no column '{name}'", path.display())
            })?;
        }
        let all: Vec<&str> = lines.collect();
        let mut t = SimTrace::default();
        for (n, line) in all.iter().enumerate() {
            let fields: Vec<&str> = line.split(',').collect();
            let last = n + 1 == all.len();
            if fields.len() < cols.len() && last {
                break;
            }
            let mut row = [0.0f64; SIM_COLUMNS.len()];
            for (k, &i) in idx.iter().enumerate() {
                let f = fields.get(i).map(|s| s.trim()).unwrap_or("");
                row[k] = match f.parse::<f64>() {
                    Ok(v) => v,
                    Err(_) if last => return Ok(t),
                    Err(_) => anyhow::bail!(
                        "{}:{}: column '{}': not a number: '{f}'",
                        path.display(),
                        n + 2,
                        SIM_COLUMNS[k]
                    ),
                };
            }
            t.time_s.push(row[0]);
            t.base_x.push(row[1]);
            t.base_z.push(row[2]);
            t.roll.push(row[3]);
            t.pitch.push(row[4]);
            t.roll_rate.push(row[5]);
            t.pitch_rate.push(row[6]);
            for leg in 0..4 {
                t.fz[leg].push(row[7 + leg]);
            }
            t.base_y.push(row[11]);
        }
        Ok(t)
    }

    /// Reads and parses `path`.
    pub fn load(path: &Path) -> anyhow::Result<SimTrace> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", path.display()))?;
        Self::parse(path, &text)
    }

    /// A new trace with `f` applied to every column.
    fn map_columns(&self, f: impl Fn(&Vec<f64>) -> Vec<f64>) -> SimTrace {
        SimTrace {
            time_s: f(&self.time_s),
            base_x: f(&self.base_x),
            base_y: f(&self.base_y),
            base_z: f(&self.base_z),
            roll: f(&self.roll),
            pitch: f(&self.pitch),
            roll_rate: f(&self.roll_rate),
            pitch_rate: f(&self.pitch_rate),
            fz: [
                f(&self.fz[0]),
                f(&self.fz[1]),
                f(&self.fz[2]),
                f(&self.fz[3]),
            ],
        }
    }

    /// The samples at and after simulation time `t0` (s), as a new trace.
    pub fn after(&self, t0: f64) -> SimTrace {
        let k = self
            .time_s
            .iter()
            .position(|&t| t >= t0)
            .unwrap_or(self.time_s.len());
        self.map_columns(|v| v[k.min(v.len())..].to_vec())
    }

    /// Keeps the first `n` samples.
    pub fn truncate(&mut self, n: usize) {
        for v in [
            &mut self.time_s,
            &mut self.base_x,
            &mut self.base_y,
            &mut self.base_z,
            &mut self.roll,
            &mut self.pitch,
            &mut self.roll_rate,
            &mut self.pitch_rate,
        ] {
            v.truncate(n);
        }
        for v in &mut self.fz {
            v.truncate(n);
        }
    }

    /// Keeps the samples up to simulation time `t_s` (s), the one at `t_s` included (1 ns of
    /// slack): a trip's own state sample stays in the trace.
    pub fn keep_until(&mut self, t_s: f64) {
        let n = self
            .time_s
            .iter()
            .position(|&x| x > t_s + 1e-9)
            .unwrap_or(self.len());
        self.truncate(n);
    }

    /// The samples whose base x (m, world) satisfies `keep`, as a new trace.
    pub fn select(&self, keep: impl Fn(f64) -> bool) -> SimTrace {
        let idx: Vec<usize> = (0..self.len()).filter(|&i| keep(self.base_x[i])).collect();
        self.map_columns(|v| idx.iter().map(|&i| v[i]).collect())
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }
}

/// One cycle of the daemon's telemetry, reduced to what the metrics use.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DaemonSample {
    /// HAL time of the state answered, s.
    pub time_s: f64,
    /// Base roll and pitch from the IMU, rad.
    pub roll_pitch: [f64; 2],
    /// Attitude controller commanded angles (roll, pitch), rad.
    pub attitude_command: [f64; 2],
    /// Wake-up latency, µs.
    pub wake_us: f64,
    /// Compute time of the cycle, µs.
    pub compute_us: f64,
    /// Estimated vertical contact force per leg (eq. 3.28), N.
    pub contact_fz: [f64; 4],
    /// Contact-frame height reference per leg, m (base frame).
    pub z_reference: [f64; 4],
    /// Contact-frame actual height per leg, m (base frame).
    pub z_actual: [f64; 4],
    /// Attitude Δz per leg (eq. 5.3), m.
    pub attitude_dz: [f64; 4],
}

impl From<&chiron_ipc_types::Telemetry> for DaemonSample {
    fn from(t: &chiron_ipc_types::Telemetry) -> Self {
        let leg = |f: &dyn Fn(&chiron_ipc_types::LegTelemetry) -> f64| {
            [f(&t.legs[0]), f(&t.legs[1]), f(&t.legs[2]), f(&t.legs[3])]
        };
        DaemonSample {
            time_s: t.hal_time_s,
            roll_pitch: t.base_roll_pitch,
            attitude_command: t.attitude_command,
            wake_us: t.wake_us,
            compute_us: t.compute_us,
            contact_fz: leg(&|l| l.contact_fz),
            z_reference: leg(&|l| l.z_reference),
            z_actual: leg(&|l| l.z_actual),
            attitude_dz: leg(&|l| l.attitude_dz),
        }
    }
}

/// Header of the daemon telemetry CSV written by [`write_daemon_csv`].
pub const DAEMON_CSV_HEADER: &str = "time_s,roll,pitch,attitude_roll,attitude_pitch,wake_us,compute_us,\
fz_est_1,fz_est_2,fz_est_3,fz_est_4,z_ref_1,z_ref_2,z_ref_3,z_ref_4,z_1,z_2,z_3,z_4,dz_1,dz_2,dz_3,dz_4";

/// Writes daemon samples as CSV (header [`DAEMON_CSV_HEADER`]; SI units, rad, µs).
pub fn write_daemon_csv(path: &Path, samples: &[DaemonSample]) -> anyhow::Result<()> {
    let f = std::fs::File::create(path)
        .map_err(|e| anyhow::anyhow!("{}: cannot create: {e}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    let io = |e: std::io::Error| anyhow::anyhow!("{}: write failed: {e}", path.display());
    writeln!(w, "{DAEMON_CSV_HEADER}").map_err(io)?;
    for s in samples {
        write!(
            w,
            "{},{},{},{},{},{},{}",
            s.time_s,
            s.roll_pitch[0],
            s.roll_pitch[1],
            s.attitude_command[0],
            s.attitude_command[1],
            s.wake_us,
            s.compute_us
        )
        .map_err(io)?;
        for arr in [&s.contact_fz, &s.z_reference, &s.z_actual, &s.attitude_dz] {
            for v in arr.iter() {
                write!(w, ",{v}").map_err(io)?;
            }
        }
        writeln!(w).map_err(io)?;
    }
    w.flush().map_err(io)
}

/// Writes a run's fault holds as CSV (`time_s,cause,hold_entries`; HAL time, s).
pub fn write_trips_csv(path: &Path, trips: &[crate::runner::TripEvent]) -> anyhow::Result<()> {
    let mut text = String::from("time_s,cause,hold_entries\n");
    for t in trips {
        text.push_str(&format!("{},{},{}\n", t.time_s, t.cause, t.hold_entries));
    }
    std::fs::write(path, text).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))
}
