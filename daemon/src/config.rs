//! `chirond`'s top-level configuration, shaped like the thesis's XBot2 file (appendix A.3):
//! robot description paths, threads (`sched`, `prio`, `period`, `core_id`), plugins with their
//! params, plus the watchdog and wait strategy. Every field has a built-in default, so
//! `chirond` runs with no file at all. Unknown fields are errors; every error names the file,
//! the line and the field.

use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The configuration error of every file the daemon reads: file, line (1-based, 0 if
/// unknown), dotted field path and what is wrong (defined with the controller files' loaders
/// in `chiron-control`, shared by the daemon's own file, the robot YAML and plugin params).
pub use chiron_control::config::ConfigError;

/// Scheduling class of a thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sched {
    /// SCHED_FIFO real-time.
    Fifo,
    /// SCHED_OTHER (normal).
    Other,
}

/// One thread's settings (A.3 `xbotcore_threads` entries).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThreadConfig {
    /// Scheduling class.
    pub sched: Sched,
    /// Priority (1..99 for fifo, ignored for other).
    #[serde(default)]
    pub prio: i32,
    /// Period, s. For the RT thread this is the expected HAL period (the HAL owns the clock).
    pub period: f64,
    /// CPU core to pin to; omitted: not pinned.
    #[serde(default)]
    pub core_id: Option<usize>,
}

/// The two threads of `chirond`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Threads {
    /// The RT control thread.
    #[serde(default = "default_rt_thread")]
    pub rt_main: ThreadConfig,
    /// The non-RT thread (status, telemetry, control service, systemd).
    #[serde(default = "default_nrt_thread")]
    pub nrt_main: ThreadConfig,
}

fn default_rt_thread() -> ThreadConfig {
    ThreadConfig {
        sched: Sched::Fifo,
        prio: 60,
        period: 0.002,
        core_id: Some(1),
    }
}

fn default_nrt_thread() -> ThreadConfig {
    ThreadConfig {
        sched: Sched::Other,
        prio: 0,
        period: 0.005,
        core_id: None,
    }
}

impl Default for Threads {
    fn default() -> Self {
        Threads {
            rt_main: default_rt_thread(),
            nrt_main: default_nrt_thread(),
        }
    }
}

/// The robot description.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// URDF path; omitted: the built-in CENTAURO-like robot.
    #[serde(default)]
    pub urdf_path: Option<PathBuf>,
    /// Joint gains and homing posture (`motor_pd`, `q_init`), CENTAURO-yaml shaped; omitted:
    /// the built-in robot's.
    #[serde(default)]
    pub robot_config_path: Option<PathBuf>,
}

/// One plugin (A.3 `xbotcore_plugins` entries).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PluginConfig {
    /// Plugin type (`homing`, …).
    #[serde(rename = "type")]
    pub kind: String,
    /// Thread it runs on (`rt_main`).
    #[serde(default = "default_thread_name")]
    pub thread: String,
    /// Start it as soon as a HAL is there.
    #[serde(default)]
    pub autostart: bool,
    /// Type-specific parameters.
    #[serde(default)]
    pub params: serde_yaml::Value,
}

fn default_thread_name() -> String {
    "rt_main".to_string()
}

/// How the RT thread waits for the next state sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitStrategy {
    /// Block on the iceoryx2 state event.
    Event,
    /// Sleep until `spin_margin_us` before the next expected sample, then poll.
    SpinThenWait,
    /// Sleep on the clock until `spin_margin_us` before the HAL's next cycle starts (the
    /// last state's `deadline_ns`: the HAL's period and phase), then poll for the sample for
    /// at most `rt_loop::SPIN_LIMIT_NS` past that time, then block on the event (a late or a
    /// lockstep HAL costs no CPU). The default: the daemon is already awake when the state
    /// arrives, so the cross-process event wake-up is off the path, for a spin of about
    /// `spin_margin_us` per period.
    SleepThenSpin,
}

/// Watchdog and wait settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogConfig {
    /// HAL silent for this many periods → "HAL lost", plugins stopped.
    #[serde(default = "default_hal_lost_periods")]
    pub hal_lost_periods: u32,
    /// Deadline misses within `overrun_window` cycles that escalate to stopping the plugins
    /// (fault state); 0 disables the escalation.
    #[serde(default = "default_overrun_limit")]
    pub overrun_limit: u32,
    /// Window for `overrun_limit`, cycles.
    #[serde(default = "default_overrun_window")]
    pub overrun_window: u32,
    /// A lockstep HAL (simulator waiting for each command) may pause between samples for as
    /// long as its physics takes; it counts as lost only after this much silence, s.
    #[serde(default = "default_lockstep_hal_lost")]
    pub lockstep_hal_lost_s: f64,
    /// Wait strategy of the RT thread.
    #[serde(default = "default_wait")]
    pub wait: WaitStrategy,
    /// Spin-then-wait: how long before the expected sample to start polling, µs.
    #[serde(default = "default_spin_margin")]
    pub spin_margin_us: u32,
    /// Wake-up latency the daemon asks of every CPU while it runs (PM QoS,
    /// `/dev/cpu_dma_latency`), µs; `null` (the default): no request. 0 keeps idle cores
    /// polling instead of sleeping, so the cycle does not start on cold caches after the
    /// ~1.9 ms the RT thread sleeps — for a dedicated computer: on a shared virtual machine
    /// the host preempts vCPUs that never halt, and the HAL's silences grow (README
    /// "Configuration"). A device it cannot open is a warning (the unit's udev rule gives it
    /// to group `chiron`).
    #[serde(default = "default_cpu_dma_latency")]
    pub cpu_dma_latency_us: Option<u32>,
    /// Damping of the safe command the daemon sends (NaN state, no plugin, fault), N·m·s/rad.
    #[serde(default = "default_safe_damping")]
    pub safe_damping: f64,
}

/// 10 periods (20 ms at 2 ms). The HAL is what catches a dead daemon (HAL hold after
/// `--hold-cycles`) and the drives catch a dead HAL (their heartbeat consumer); the daemon's
/// HAL-lost only decides when it gives up on the HAL, and that is a fault that stops every
/// plugin until an operator restarts one. At 3 periods (6 ms) scheduling gaps of a loaded
/// machine — a daemon without SCHED_FIFO, several robots on two cores in the test suite —
/// declared live HALs lost.
fn default_hal_lost_periods() -> u32 {
    10
}
fn default_overrun_limit() -> u32 {
    0
}
fn default_overrun_window() -> u32 {
    500
}
fn default_lockstep_hal_lost() -> f64 {
    0.5
}
/// Sleep on the clock, then spin: `scripts/bench-wake` on this 2-core VM (quiet, 20 s per
/// mode): state→command p99 110.6 µs at 8.3 % of a core (margin 100 µs) against 207–342 µs
/// at 2.2–3.1 % for `event`, cyclictest's p99 of the same runs 171–182 µs.
fn default_wait() -> WaitStrategy {
    WaitStrategy::SleepThenSpin
}
fn default_spin_margin() -> u32 {
    // covers the timer wake-up latency of this class of machine at p50–p90 (a later wake
    // still finds the state waiting): chirond 8.3 % of a core at 2 ms in scripts/bench-wake
    // (6.3 % at 60 µs, whose p99 was 148 µs against 111 µs)
    100
}
/// No request. On this 2-core VM a request of 0 makes the cycle paced at 2 ms 2× faster
/// (`chirond bench cycle --pace-us 2000 --latency-request`: p50 16 µs against 28–41) but the
/// host then preempts the polling vCPUs for milliseconds: daemon + dummy HAL at
/// `hal_lost_periods: 3`, 30 s, 6–10 HAL-lost events and 28–33 deadline misses with it against
/// 0–1 and 8–21 without, and five system tests failed with it as the default.
fn default_cpu_dma_latency() -> Option<u32> {
    None
}
fn default_safe_damping() -> f64 {
    20.0
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        WatchdogConfig {
            hal_lost_periods: default_hal_lost_periods(),
            lockstep_hal_lost_s: default_lockstep_hal_lost(),
            overrun_limit: default_overrun_limit(),
            overrun_window: default_overrun_window(),
            wait: default_wait(),
            spin_margin_us: default_spin_margin(),
            cpu_dma_latency_us: default_cpu_dma_latency(),
            safe_damping: default_safe_damping(),
        }
    }
}

/// The daemon's safe state and final torque-rate limit (DESIGN.md, "Safety model").
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Largest rate of change of every joint's applied torque, N·m/s, on the daemon's final
    /// command (plugins and hold alike), counted from the torque the HAL reports as applied.
    #[serde(default = "default_torque_rate")]
    pub torque_rate: f64,
    /// Per-joint overrides of `torque_rate`: exact joint name → N·m/s.
    #[serde(default)]
    pub torque_rate_joints: BTreeMap<String, f64>,
    /// Daemon hold: time to blend from the applied torque into the hold law, s.
    #[serde(default = "default_hold_ramp")]
    pub hold_ramp_s: f64,
    /// Daemon hold: deceleration of the wheels (velocity-driven joints), rad/s².
    #[serde(default = "default_wheel_deceleration")]
    pub wheel_deceleration: f64,
    /// Daemon hold: add the contact-force (weight-support) feed-forward to gravity.
    #[serde(default = "default_true")]
    pub weight_support: bool,
    /// States missed in a row (a sequence gap) after which the daemon counts itself stalled:
    /// the HAL held the robot meanwhile, so the plugins stop and the daemon holds.
    #[serde(default = "default_stall_cycles")]
    pub stall_cycles: u32,
    /// The RT thread silent for this long (or ended) is a fatal fault: the daemon stops
    /// sending `WATCHDOG=1` and exits non-zero, s.
    #[serde(default = "default_rt_stall")]
    pub rt_stall_s: f64,
}

fn default_torque_rate() -> f64 {
    crate::safety::DEFAULT_TORQUE_RATE
}
fn default_hold_ramp() -> f64 {
    0.3
}
fn default_wheel_deceleration() -> f64 {
    4.0
}
fn default_true() -> bool {
    true
}
fn default_stall_cycles() -> u32 {
    8
}
fn default_rt_stall() -> f64 {
    1.0
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            torque_rate: default_torque_rate(),
            torque_rate_joints: BTreeMap::new(),
            hold_ramp_s: default_hold_ramp(),
            wheel_deceleration: default_wheel_deceleration(),
            weight_support: true,
            stall_cycles: default_stall_cycles(),
            rt_stall_s: default_rt_stall(),
        }
    }
}

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    /// Robot description.
    #[serde(default)]
    pub robot: RobotConfig,
    /// Threads.
    #[serde(default)]
    pub threads: Threads,
    /// Plugins by name.
    #[serde(default = "default_plugins")]
    pub plugins: BTreeMap<String, PluginConfig>,
    /// Watchdog.
    #[serde(default)]
    pub watchdog: WatchdogConfig,
    /// Safe state and torque-rate limit.
    #[serde(default)]
    pub safety: SafetyConfig,
    /// Where the file was read from (not a YAML field).
    #[serde(skip)]
    pub source: String,
    /// The file's text (for locating fields in later errors).
    #[serde(skip)]
    pub text: String,
}

fn default_plugins() -> BTreeMap<String, PluginConfig> {
    let mut m = BTreeMap::new();
    m.insert(
        "homing".to_string(),
        PluginConfig {
            kind: "homing".into(),
            thread: "rt_main".into(),
            autostart: true,
            params: serde_yaml::Value::Null,
        },
    );
    m
}

impl Default for DaemonConfig {
    fn default() -> Self {
        DaemonConfig {
            robot: RobotConfig::default(),
            threads: Threads::default(),
            plugins: default_plugins(),
            watchdog: WatchdogConfig::default(),
            safety: SafetyConfig::default(),
            source: "<built-in>".to_string(),
            text: String::new(),
        }
    }
}

impl DaemonConfig {
    /// Reads and validates a file. Relative paths inside it are relative to the file's folder.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::at(file.clone(), 0, "(file)", e.to_string()))?;
        let mut cfg = Self::parse(&text, &file)?;
        let base = path.parent().unwrap_or(Path::new("."));
        for p in [&mut cfg.robot.urdf_path, &mut cfg.robot.robot_config_path]
            .into_iter()
            .flatten()
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// [`DaemonConfig::load`] (or the built-in defaults without a file), with `--set` overrides
    /// applied first: each `dotted.key=value` replaces (or adds) that key of the file, the value
    /// read as YAML (`250`, `fifo`, `{sched: fifo, prio: 60}`). For a run that differs from the
    /// installed file in a field or two (a test, an experiment) without a copy of the file.
    pub fn load_with_overrides(path: Option<&Path>, sets: &[String]) -> Result<Self, ConfigError> {
        if sets.is_empty() {
            return match path {
                Some(p) => Self::load(p),
                None => Ok(Self::default()),
            };
        }
        let (file, text) = match path {
            Some(p) => (
                p.display().to_string(),
                std::fs::read_to_string(p).map_err(|e| {
                    ConfigError::at(p.display().to_string(), 0, "(file)", e.to_string())
                })?,
            ),
            None => ("<built-in>".to_string(), String::new()),
        };
        let merged = apply_overrides(&text, &file, sets)?;
        let source = format!("{file} with --set");
        // Lines of the merged text are not lines of the file: errors say line 0 (unknown).
        let unlocated = |mut e: ConfigError| {
            e.line = 0;
            e
        };
        let mut cfg = Self::parse(&merged, &source).map_err(unlocated)?;
        if let Some(base) = path.map(|p| p.parent().unwrap_or(Path::new("."))) {
            for p in [&mut cfg.robot.urdf_path, &mut cfg.robot.robot_config_path]
                .into_iter()
                .flatten()
            {
                if p.is_relative() {
                    *p = base.join(&*p);
                }
            }
        }
        cfg.validate().map_err(unlocated)?;
        Ok(cfg)
    }

    /// Parses YAML text (no file-system checks; see [`DaemonConfig::validate`]).
    pub fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let mut cfg: DaemonConfig = if text.trim().is_empty() {
            DaemonConfig::default()
        } else {
            serde_yaml::from_str(text).map_err(|e| yaml_error(&e, file))?
        };
        cfg.source = file.to_string();
        cfg.text = text.to_string();
        Ok(cfg)
    }

    /// An error about `field` (dotted path), located at the line where its last key appears.
    pub fn error(&self, field: &str, message: impl Into<String>) -> ConfigError {
        ConfigError::at(
            self.source.clone(),
            locate(&self.text, field),
            field,
            message,
        )
    }

    /// Checks values and referenced files.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (name, t) in [
            ("rt_main", &self.threads.rt_main),
            ("nrt_main", &self.threads.nrt_main),
        ] {
            if !(t.period.is_finite() && t.period > 0.0 && t.period <= 1.0) {
                return Err(self.error(
                    &format!("threads.{name}.period"),
                    format!("must be in (0, 1] s, got {}", t.period),
                ));
            }
            if t.sched == Sched::Fifo && !(1..=99).contains(&t.prio) {
                return Err(self.error(
                    &format!("threads.{name}.prio"),
                    format!("fifo priority must be 1..99, got {}", t.prio),
                ));
            }
        }
        if self.watchdog.hal_lost_periods == 0 {
            return Err(self.error("watchdog.hal_lost_periods", "must be at least 1"));
        }
        if !(self.watchdog.lockstep_hal_lost_s.is_finite()
            && self.watchdog.lockstep_hal_lost_s > 0.0)
        {
            return Err(self.error("watchdog.lockstep_hal_lost_s", "must be > 0 s"));
        }
        if !(self.watchdog.safe_damping.is_finite() && self.watchdog.safe_damping >= 0.0) {
            return Err(self.error("watchdog.safe_damping", "must be finite and >= 0"));
        }
        let sf = &self.safety;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(sf.torque_rate) {
            return Err(self.error(
                "safety.torque_rate",
                format!("must be finite and > 0 N·m/s, got {}", sf.torque_rate),
            ));
        }
        for (name, r) in &sf.torque_rate_joints {
            if !positive(*r) {
                return Err(self.error(
                    &format!("safety.torque_rate_joints.{name}"),
                    format!("must be finite and > 0 N·m/s, got {r}"),
                ));
            }
        }
        if !(sf.hold_ramp_s.is_finite() && (0.0..=10.0).contains(&sf.hold_ramp_s)) {
            return Err(self.error(
                "safety.hold_ramp_s",
                format!("must be in [0, 10] s, got {}", sf.hold_ramp_s),
            ));
        }
        if !positive(sf.wheel_deceleration) {
            return Err(self.error(
                "safety.wheel_deceleration",
                format!(
                    "must be finite and > 0 rad/s², got {}",
                    sf.wheel_deceleration
                ),
            ));
        }
        if sf.stall_cycles == 0 {
            return Err(self.error("safety.stall_cycles", "must be at least 1"));
        }
        if !(sf.rt_stall_s.is_finite() && sf.rt_stall_s >= 0.1) {
            return Err(self.error(
                "safety.rt_stall_s",
                format!("must be >= 0.1 s, got {}", sf.rt_stall_s),
            ));
        }
        for (field, p) in [
            ("robot.urdf_path", &self.robot.urdf_path),
            ("robot.robot_config_path", &self.robot.robot_config_path),
        ] {
            if let Some(p) = p
                && !p.is_file()
            {
                return Err(self.error(field, format!("file not found: {}", p.display())));
            }
        }
        for (name, p) in &self.plugins {
            if p.thread != "rt_main" {
                return Err(self.error(
                    &format!("plugins.{name}.thread"),
                    format!("unknown thread '{}' (plugins run on rt_main)", p.thread),
                ));
            }
        }
        Ok(())
    }
}

/// `text` (a configuration file's YAML, or empty) with each `dotted.key=value` of `sets` written
/// into it, as YAML text again. Errors name the `--set` argument that is wrong.
fn apply_overrides(text: &str, file: &str, sets: &[String]) -> Result<String, ConfigError> {
    use serde_yaml::{Mapping, Value};
    let mut doc: Value = if text.trim().is_empty() {
        Value::Mapping(Mapping::new())
    } else {
        serde_yaml::from_str(text).map_err(|e| yaml_error(&e, file))?
    };
    for set in sets {
        let bad = |why: &str| ConfigError::at("--set", 0, set.clone(), why.to_string());
        let (key, value) = set
            .split_once('=')
            .ok_or_else(|| bad("expected KEY=VALUE, e.g. watchdog.hal_lost_periods=50"))?;
        let path: Vec<&str> = key.trim().split('.').collect();
        if path.iter().any(|k| k.is_empty()) {
            return Err(bad("the key has an empty part"));
        }
        let value: Value =
            serde_yaml::from_str(value).map_err(|e| bad(&format!("the value is not YAML: {e}")))?;
        let mut node = &mut doc;
        for (i, k) in path.iter().enumerate() {
            let Value::Mapping(map) = node else {
                return Err(bad(&format!(
                    "`{}` is not a mapping in {file}",
                    path[..i].join(".")
                )));
            };
            let k = Value::String((*k).to_string());
            if i + 1 == path.len() {
                map.insert(k, value);
                break;
            }
            node = map
                .entry(k)
                .or_insert_with(|| Value::Mapping(Mapping::new()));
        }
    }
    // A section written without a value (`robot:` followed by comments only, as in the shipped
    // file) reads as its defaults from the file, but as `null` once written out again: drop
    // such top-level sections so they read as omitted, which is what they meant. A null
    // inside a section is a value (`watchdog.cpu_dma_latency_us: null`: no request) and stays.
    if let Value::Mapping(m) = &mut doc {
        m.retain(|_, v| !v.is_null());
    }
    serde_yaml::to_string(&doc).map_err(|e| ConfigError::at(file, 0, "(document)", e.to_string()))
}

fn yaml_error(e: &serde_yaml::Error, file: &str) -> ConfigError {
    let line = e.location().map(|l| l.line()).unwrap_or(0);
    let msg = e.to_string();
    // serde_yaml prefixes the dotted path ("plugins.homing: unknown field ..."); keep it as field.
    let (field, message) = match msg.split_once(": ") {
        Some((f, m)) if !f.contains(' ') => (f.to_string(), m.to_string()),
        _ => ("(document)".to_string(), msg.clone()),
    };
    let message = match message.rfind(" at line ") {
        Some(i) => message[..i].to_string(),
        None => message,
    };
    ConfigError::at(file, line, field, message)
}

/// 1-based line where the dotted `field` path's last key is written (following the nesting),
/// 0 if not found.
fn locate(text: &str, field: &str) -> usize {
    let mut start = 0usize;
    let mut found = 0usize;
    for key in field.split('.') {
        let mut hit = None;
        for (i, line) in text.lines().enumerate().skip(start) {
            let t = line.trim_start();
            if t.starts_with(&format!("{key}:")) || t.starts_with(&format!("\"{key}\":")) {
                hit = Some(i);
                break;
            }
        }
        match hit {
            Some(i) => {
                start = i + 1;
                found = i + 1;
            }
            None => return found,
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_gives_the_built_in_defaults() {
        let c = DaemonConfig::parse("", "x.yaml").unwrap();
        assert_eq!(c.threads.rt_main.prio, 60);
        assert!(c.plugins["homing"].autostart);
        assert_eq!(c.watchdog.hal_lost_periods, 10);
    }

    #[test]
    fn a3_shaped_file_parses() {
        let text = "threads:\n  rt_main: {sched: fifo, prio: 70, period: 0.002, core_id: 1}\n  nrt_main: {sched: other, prio: 0, period: 0.01}\nplugins:\n  homing:\n    type: homing\n    thread: rt_main\n    params: {duration: 2.0}\n";
        let c = DaemonConfig::parse(text, "a.yaml").unwrap();
        assert_eq!(c.threads.rt_main.prio, 70);
        assert_eq!(c.plugins["homing"].kind, "homing");
        c.validate().unwrap();
    }

    #[test]
    fn unknown_field_names_file_line_and_field() {
        let text = "threads:\n  rt_main: {sched: fifo, prio: 60, period: 0.002}\nwatchdog:\n  hal_lost_period: 3\n";
        let e = DaemonConfig::parse(text, "bad.yaml").unwrap_err();
        assert_eq!(e.file, "bad.yaml");
        assert_eq!(e.line, 4);
        assert_eq!(e.field, "watchdog");
        assert!(e.message.contains("hal_lost_period"), "{e}");
    }

    #[test]
    fn wrong_type_names_the_field() {
        let e = DaemonConfig::parse(
            "threads:\n  rt_main:\n    sched: fifo\n    prio: high\n    period: 0.002\n",
            "t.yaml",
        )
        .unwrap_err();
        assert_eq!(e.line, 4);
        assert!(e.field.contains("threads.rt_main"), "{e}");
        assert!(e.to_string().starts_with("t.yaml:4:"), "{e}");
    }

    #[test]
    fn missing_urdf_is_located() {
        let text = "robot:\n  urdf_path: /nonexistent/robot.urdf\n";
        let c = DaemonConfig::parse(text, "m.yaml").unwrap();
        let e = c.validate().unwrap_err();
        assert_eq!((e.line, e.field.as_str()), (2, "robot.urdf_path"));
        assert!(e.message.contains("/nonexistent/robot.urdf"));
    }

    #[test]
    fn safety_settings_parse_and_bad_values_name_the_field() {
        let c = DaemonConfig::parse(
            "safety:\n  torque_rate: 3000\n  torque_rate_joints: {knee_pitch_1: 2000}\n  hold_ramp_s: 0.5\n",
            "s.yaml",
        )
        .unwrap();
        c.validate().unwrap();
        assert_eq!(c.safety.torque_rate, 3000.0);
        assert_eq!(c.safety.torque_rate_joints["knee_pitch_1"], 2000.0);
        assert_eq!(c.safety.stall_cycles, 8);
        for (text, field) in [
            ("safety:\n  torque_rate: -1\n", "safety.torque_rate"),
            ("safety:\n  torque_rate: .nan\n", "safety.torque_rate"),
            (
                "safety:\n  torque_rate_joints: {knee_pitch_1: 0}\n",
                "safety.torque_rate_joints.knee_pitch_1",
            ),
            ("safety:\n  hold_ramp_s: 20\n", "safety.hold_ramp_s"),
            ("safety:\n  stall_cycles: 0\n", "safety.stall_cycles"),
        ] {
            let e = DaemonConfig::parse(text, "s.yaml")
                .unwrap()
                .validate()
                .unwrap_err();
            assert_eq!(e.field, field, "{text}: {e}");
            assert_eq!(e.line, 2, "{text}: {e}");
        }
    }

    #[test]
    fn bad_priority_is_refused() {
        let c = DaemonConfig::parse(
            "threads:\n  rt_main: {sched: fifo, prio: 150, period: 0.002}\n",
            "p.yaml",
        )
        .unwrap();
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, "threads.rt_main.prio");
        assert_eq!(e.line, 2);
    }

    #[test]
    fn set_overrides_a_field_of_the_file_and_keeps_the_rest() {
        let dir = std::env::temp_dir().join(format!("chiron-set-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("c.yaml");
        std::fs::write(
            &file,
            "watchdog:\n  hal_lost_periods: 10\n  safe_damping: 7.5\nplugins:\n  homing: {type: homing}\n",
        )
        .unwrap();
        let sets = [
            "watchdog.hal_lost_periods=250".to_string(),
            "safety.stall_cycles=250".to_string(),
            "threads.rt_main={sched: other, prio: 0, period: 0.004}".to_string(),
        ];
        let c = DaemonConfig::load_with_overrides(Some(&file), &sets).unwrap();
        assert_eq!(c.watchdog.hal_lost_periods, 250);
        assert_eq!(c.watchdog.safe_damping, 7.5, "the file's other fields stay");
        assert_eq!(c.safety.stall_cycles, 250);
        assert_eq!(c.threads.rt_main.period, 0.004);
        assert!(c.plugins.contains_key("homing"));
        // the shipped file (keys with only comments under them) takes a --set too
        let shipped =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/chirond/chirond.yaml");
        let c = DaemonConfig::load_with_overrides(Some(&shipped), &sets[..2]).unwrap();
        let plain = DaemonConfig::load(&shipped).unwrap();
        assert_eq!(c.watchdog.hal_lost_periods, 250);
        assert_eq!(c.safety.stall_cycles, 250);
        assert_eq!(c.robot.urdf_path, plain.robot.urdf_path);
        assert_eq!(c.plugins.len(), plain.plugins.len());
        assert_eq!(c.watchdog.spin_margin_us, plain.watchdog.spin_margin_us);
        // a null inside a section is a value, not an omission
        let on = ["watchdog.cpu_dma_latency_us=0".to_string()];
        let c = DaemonConfig::load_with_overrides(Some(&shipped), &on).unwrap();
        assert_eq!(c.watchdog.cpu_dma_latency_us, Some(0));
        assert_eq!(plain.watchdog.cpu_dma_latency_us, None);
        let text = std::fs::read_to_string(&shipped).unwrap();
        let with_zero = dir.join("zero.yaml");
        std::fs::write(
            &with_zero,
            text.replace("cpu_dma_latency_us: null", "cpu_dma_latency_us: 0"),
        )
        .unwrap();
        let off = ["watchdog.cpu_dma_latency_us=null".to_string()];
        let c = DaemonConfig::load_with_overrides(Some(&with_zero), &off).unwrap();
        assert_eq!(c.watchdog.cpu_dma_latency_us, None);
        // without a file: over the built-in defaults
        let c = DaemonConfig::load_with_overrides(None, &sets[..1]).unwrap();
        assert_eq!(c.watchdog.cpu_dma_latency_us, None);
        assert_eq!(c.watchdog.hal_lost_periods, 250);
        assert!(
            c.plugins.contains_key("homing"),
            "the built-in plugins stay"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_bad_set_names_the_argument_or_the_field() {
        for (set, field) in [
            ("watchdog.hal_lost_periods", "watchdog.hal_lost_periods"),
            ("watchdog..x=1", "watchdog..x=1"),
            (
                "watchdog.hal_lost_periods=[1",
                "watchdog.hal_lost_periods=[1",
            ),
        ] {
            let e = DaemonConfig::load_with_overrides(None, &[set.to_string()]).unwrap_err();
            assert_eq!(e.file, "--set", "{set}: {e}");
            assert_eq!(e.field, field, "{set}: {e}");
        }
        // a typo in the key is the configuration's own unknown-field error
        let e = DaemonConfig::load_with_overrides(None, &["watchdog.hal_lost_period=3".into()])
            .unwrap_err();
        assert!(e.message.contains("unknown field"), "{e}");
        assert!(e.file.ends_with("with --set"), "{e}");
        // a value the validation refuses
        let e = DaemonConfig::load_with_overrides(None, &["watchdog.hal_lost_periods=0".into()])
            .unwrap_err();
        assert_eq!(e.field, "watchdog.hal_lost_periods", "{e}");
    }
}
