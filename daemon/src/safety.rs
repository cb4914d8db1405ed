//! The daemon's safe state and its bumpless final stage (DESIGN.md, "Safety model").
//!
//! * [`DaemonHold`]: every joint goes to joint impedance at the posture measured when the hold
//!   began, with the model's gravity and weight-support feed-forward (`g − J_cᵀ F_c` of
//!   eq. 3.21 with the contact forces of eq. 3.25–3.28, evaluated once at the held posture),
//!   blended in from the torque the HAL applied at entry over `hold_ramp_s`. Velocity-driven
//!   joints (the wheels: no stiffness in `motor_pd`) are not locked: their velocity reference
//!   comes down from the measured velocity to zero at a bounded deceleration.
//! * [`RateLimiter`]: one torque-rate limit per joint (N·m/s) on the daemon's final command,
//!   whatever produced it (plugins or the hold). It predicts the torque the HAL's drive law
//!   will apply for each set-point at the measured state and moves the feed-forward so that
//!   this torque is within `rate · period` of the torque the HAL reports as applied.
//!
//! Both are fixed-size and allocation-free after construction (RT path).

use crate::plugin::{CycleInput, Dynamics};
use chiron_control::contact::ContactEstimator;
use chiron_ipc_types::drive::joint_effort;
use chiron_ipc_types::{HoldCause, JointMode, JointSetpoint, MAX_JOINTS};
use chiron_model::FrameId;
use chiron_model::nalgebra::{DMatrix, DVector, Matrix6xX, Vector6};

/// Settings of the hold and the rate limiter, resolved per model joint.
#[derive(Debug, Clone, Copy)]
pub struct SafetySettings {
    /// Largest rate of change of each joint's applied torque, N·m/s (N/s), model order.
    pub torque_rate: [f64; MAX_JOINTS],
    /// Time the hold takes to blend from the applied torque to its own law, s (0: at once).
    pub hold_ramp_s: f64,
    /// Deceleration of velocity-driven joints (wheels) in hold, rad/s².
    pub wheel_deceleration: f64,
    /// Damping in hold of joints with no `motor_pd` gains at all, N·m·s/rad.
    pub hold_damping: f64,
    /// Add the contact-force (weight-support) feed-forward to gravity in hold.
    pub weight_support: bool,
}

impl SafetySettings {
    /// The defaults: [`DEFAULT_TORQUE_RATE`] on every joint, a 0.3 s ramp, 4 rad/s² wheel
    /// deceleration, 20 N·m·s/rad damping, weight support on.
    pub fn defaults() -> Self {
        SafetySettings {
            torque_rate: [DEFAULT_TORQUE_RATE; MAX_JOINTS],
            hold_ramp_s: 0.3,
            wheel_deceleration: 4.0,
            hold_damping: 20.0,
            weight_support: true,
        }
    }
}

/// Default torque rate, N·m/s: 10 N·m per 2 ms cycle. High enough that no controller in
/// normal operation meets it (a wheel meeting a box at 1 m/s against 10000 N/m asks several
/// N·m per cycle; 500 N·m/s made the leg impedance loop limit-cycle), low enough that a step
/// of a full CENTAURO knee torque (~300 N·m) takes 60 ms instead of one cycle.
pub const DEFAULT_TORQUE_RATE: f64 = 5000.0;

/// The contact frames the weight-support feed-forward uses when the model has them (the legs'
/// distal links of the built-in stack of tasks).
pub const CONTACT_FRAMES: [&str; 4] = ["contact_1", "contact_2", "contact_3", "contact_4"];

/// The daemon hold: posture, feed-forward and ramp of the current hold.
pub struct DaemonHold {
    settings: SafetySettings,
    n: usize,
    gains: [(f64, f64); MAX_JOINTS],
    active: bool,
    cause: HoldCause,
    joint: u32,
    since_s: f64,
    elapsed_s: f64,
    q_hold: [f64; MAX_JOINTS],
    tau_entry: [f64; MAX_JOINTS],
    tau_ff: [f64; MAX_JOINTS],
    wheel_v: [f64; MAX_JOINTS],
    contacts: [Option<FrameId>; 4],
    z_rows: DMatrix<f64>,
    jac: Matrix6xX<f64>,
    y: DVector<f64>,
    estimator: ContactEstimator,
    model_ff_ok: bool,
}

impl DaemonHold {
    /// Allocates for `n` joints with their `motor_pd` gains (model order) and the model's
    /// contact frames (`None` where the model lacks one: gravity only, no weight support).
    pub fn new(
        settings: SafetySettings,
        gains: &[(f64, f64)],
        model: &chiron_model::Model,
    ) -> Self {
        let n = gains.len().min(MAX_JOINTS);
        let mut g = [(0.0, 0.0); MAX_JOINTS];
        g[..n].copy_from_slice(&gains[..n]);
        let nv = model.nv();
        let mut contacts = [None; 4];
        for (c, name) in contacts.iter_mut().zip(CONTACT_FRAMES) {
            *c = model.frame_id(name);
        }
        DaemonHold {
            settings,
            n,
            gains: g,
            active: false,
            cause: HoldCause::None,
            joint: u32::MAX,
            since_s: 0.0,
            elapsed_s: 0.0,
            q_hold: [0.0; MAX_JOINTS],
            tau_entry: [0.0; MAX_JOINTS],
            tau_ff: [0.0; MAX_JOINTS],
            wheel_v: [0.0; MAX_JOINTS],
            contacts,
            z_rows: DMatrix::zeros(4, nv),
            jac: Matrix6xX::zeros(nv),
            y: DVector::zeros(nv),
            estimator: ContactEstimator::new(),
            model_ff_ok: false,
        }
    }

    /// Whether the weight-support feed-forward can be computed (all four contact frames).
    pub fn has_contacts(&self) -> bool {
        self.contacts.iter().all(Option::is_some)
    }

    /// Whether a hold is active.
    pub fn active(&self) -> bool {
        self.active
    }

    /// The cause of the current hold ([`HoldCause::None`] when not holding).
    pub fn cause(&self) -> HoldCause {
        if self.active {
            self.cause
        } else {
            HoldCause::None
        }
    }

    /// The joint (HAL order) a joint cause concerns, `u32::MAX` otherwise.
    pub fn joint(&self) -> u32 {
        self.joint
    }

    /// HAL time at which the hold began, s.
    pub fn since_s(&self) -> f64 {
        self.since_s
    }

    /// Whether the last entry computed the model feed-forward (else it holds the applied
    /// torque at entry as feed-forward).
    pub fn model_feed_forward(&self) -> bool {
        self.model_ff_ok
    }

    /// Relabels an active hold with a fault cause (an idle hold that meets a fault) without
    /// re-anchoring it. Returns true when the cause changed.
    pub fn escalate(&mut self, cause: HoldCause, joint: u32) -> bool {
        if self.active && !self.cause.is_fault() && cause.is_fault() {
            self.cause = cause;
            self.joint = joint;
            true
        } else {
            false
        }
    }

    /// Leaves the hold (a plugin took over, or a reset relabelled it).
    pub fn release(&mut self) {
        self.active = false;
        self.cause = HoldCause::None;
        self.joint = u32::MAX;
        self.since_s = 0.0;
    }

    /// Turns a fault hold into an idle one (reset request): same posture, no re-anchoring.
    pub fn clear_fault(&mut self) {
        if self.active {
            self.cause = HoldCause::Idle;
            self.joint = u32::MAX;
        }
    }

    /// Enters the hold at the state of `input` (positions, velocities, `applied` torque, model
    /// order). `dynamics`, when given, must be updated at this state: the gravity and
    /// weight-support feed-forward are computed from it; without it (or when it fails) the
    /// applied torque at entry is the feed-forward. An active hold is not re-anchored: only an
    /// idle cause is relabelled with a fault. No allocation.
    pub fn enter(
        &mut self,
        cause: HoldCause,
        joint: u32,
        input: &CycleInput,
        applied: &[f64],
        dynamics: Option<&Dynamics>,
    ) {
        if self.active {
            self.escalate(cause, joint);
            return;
        }
        let n = self.n.min(input.q.len()).min(applied.len());
        self.active = true;
        self.cause = cause;
        self.joint = joint;
        self.since_s = if input.time_s.is_finite() {
            input.time_s
        } else {
            0.0
        };
        self.elapsed_s = 0.0;
        for (m, &a) in applied.iter().enumerate().take(n) {
            self.q_hold[m] = input.q[m];
            self.tau_entry[m] = a;
            self.wheel_v[m] = input.qd[m];
            self.tau_ff[m] = a;
        }
        self.model_ff_ok = match dynamics {
            Some(d) => self.model_feed_forward_at(d, n),
            None => false,
        };
    }

    /// τ_ff = g_a − J_c,aᵀ F_c (eq. 3.21 without the impedance terms), F_c from eq. 3.28.
    fn model_feed_forward_at(&mut self, d: &Dynamics, n: usize) -> bool {
        let g = d.data.gravity_forces();
        let nv = g.len();
        if nv < 6 + n || !d.model.is_floating_base() {
            return false;
        }
        self.y.fill(0.0);
        if self.settings.weight_support && self.has_contacts() {
            for (i, c) in self.contacts.iter().enumerate() {
                let Some(f) = *c else { return false };
                d.data.frame_jacobian(&d.model, f, &mut self.jac);
                for col in 0..nv {
                    self.z_rows[(i, col)] = self.jac[(2, col)];
                }
            }
            let g_fb = Vector6::new(g[0], g[1], g[2], g[3], g[4], g[5]);
            if self.estimator.estimate(&g_fb, &self.z_rows).is_err() {
                return false;
            }
            // eq. 3.21's −J_cᵀ F_c, with F_c ≥ 0: a leg cannot pull the ground
            let f = *self.estimator.forces();
            for (i, fz) in f.iter().enumerate() {
                let fz = fz.max(0.0);
                for col in 0..nv {
                    self.y[col] -= self.z_rows[(i, col)] * fz;
                }
            }
        }
        for m in 0..n {
            let t = g[6 + m] + self.y[6 + m];
            if !t.is_finite() {
                return false;
            }
            self.tau_ff[m] = t;
        }
        true
    }

    /// One cycle of the hold's set-points (model order) into `out`, given the measured
    /// positions `q` (rad) and the period (s).
    pub fn output(&mut self, period_s: f64, q: &[f64], out: &mut [JointSetpoint]) {
        let dt = if period_s.is_finite() && period_s > 0.0 {
            period_s
        } else {
            0.0
        };
        self.elapsed_s += dt;
        let ramp = self.settings.hold_ramp_s;
        let a = if ramp > 0.0 {
            (self.elapsed_s / ramp).min(1.0)
        } else {
            1.0
        };
        let dv = self.settings.wheel_deceleration * dt;
        let n = self.n.min(out.len()).min(q.len());
        for m in 0..n {
            let (kp, kd) = self.gains[m];
            let blended_ff = (1.0 - a) * self.tau_entry[m];
            out[m] = if kp > 0.0 {
                JointSetpoint {
                    mode: JointMode::Impedance as u32,
                    reserved: 0,
                    tau_ff: blended_ff + a * self.tau_ff[m],
                    q_ref: self.q_hold[m],
                    qd_ref: 0.0,
                    kp: a * kp,
                    kd: a * kd,
                }
            } else {
                // velocity-driven (or ungained) joint: brake towards rest, never lock
                let v = self.wheel_v[m];
                self.wheel_v[m] = if v.abs() <= dv {
                    0.0
                } else {
                    v - dv * v.signum()
                };
                let kd = if kd > 0.0 {
                    kd
                } else {
                    self.settings.hold_damping
                };
                JointSetpoint {
                    mode: JointMode::Impedance as u32,
                    reserved: 0,
                    tau_ff: blended_ff,
                    q_ref: q[m],
                    qd_ref: self.wheel_v[m],
                    kp: 0.0,
                    kd: a * kd,
                }
            };
        }
    }
}

/// The per-joint torque-rate limit on the final command.
pub struct RateLimiter {
    rate: [f64; MAX_JOINTS],
    /// Fraction of the rate this cycle may use (see [`RateLimiter::begin_cycle`]).
    scale: f64,
    /// This cycle's period, s.
    period_s: f64,
    /// Largest |predicted − applied| cut in the last cycle, N·m (for status and tests).
    last_cut: f64,
}

impl RateLimiter {
    /// Limits of `settings.torque_rate` (N·m/s, model order).
    pub fn new(settings: &SafetySettings) -> Self {
        RateLimiter {
            rate: settings.torque_rate,
            scale: 1.0,
            period_s: 0.0,
            last_cut: 0.0,
        }
    }

    /// The limit of joint `m`, N·m/s.
    pub fn rate(&self, m: usize) -> f64 {
        self.rate.get(m).copied().unwrap_or(DEFAULT_TORQUE_RATE)
    }

    /// Largest correction applied in the last call, N·m.
    pub fn last_cut(&self) -> f64 {
        self.last_cut
    }

    /// Limits joint `m`'s set-point in place: when the torque the drive law will apply
    /// (clamped to `effort_max`) is farther than `rate · period` (the period given to
    /// [`RateLimiter::begin_cycle`]) from `applied` (the torque
    /// the HAL reports as applied), `tau_ff` moves so that it is at the limit; gains and
    /// references stay, so the HAL's own joint impedance keeps acting on the motion (a pure
    /// torque set-point would put this limiter inside a stiff joint-impedance loop and make it
    /// limit-cycle). An `Off` set-point becomes a torque set-point ramping to zero. The HAL
    /// applies the command one period after the state was measured, so the drive law is
    /// evaluated at the position it will see then, `q + qd · period_s`. The motion during the
    /// cycle beyond that prediction still moves an impedance joint's torque (by its
    /// stiffness times the unpredicted displacement). `sp` must be valid.
    pub fn limit(
        &mut self,
        m: usize,
        sp: &mut JointSetpoint,
        q: f64,
        qd: f64,
        applied: f64,
        effort_max: f64,
    ) {
        if !(applied.is_finite() && q.is_finite() && qd.is_finite()) {
            return;
        }
        let dt = self.period_s;
        let step = self.rate(m) * dt * self.scale;
        let q = q + qd * dt;
        let predicted = joint_effort(sp, q, qd, effort_max);
        let lo = applied - step;
        let hi = applied + step;
        if predicted >= lo && predicted <= hi {
            return;
        }
        let target = predicted.clamp(lo, hi);
        // the unclamped law value, so the HAL's own effort clamp does not undo the correction
        let raw = match JointMode::from_u32(sp.mode) {
            Some(JointMode::Impedance) => {
                sp.tau_ff + sp.kp * (sp.q_ref - q) + sp.kd * (sp.qd_ref - qd)
            }
            Some(JointMode::Torque) => sp.tau_ff,
            _ => {
                *sp = JointSetpoint {
                    mode: JointMode::Torque as u32,
                    ..JointSetpoint::OFF
                };
                0.0
            }
        };
        sp.tau_ff += target - raw;
        self.last_cut = self.last_cut.max((target - predicted).abs());
    }

    /// Starts a new cycle of `period_s` seconds. `hal_applies_commands`: the HAL reported its normal
    /// mode (it applied our last command). Otherwise (its own hold, or our last command came
    /// late) the torque it applies next may still be its own, which moves on its own by up to
    /// a cycle's change: this cycle uses half the rate, so that a command that takes effect a
    /// cycle late still stays within the rate.
    pub fn begin_cycle(&mut self, period_s: f64, hal_applies_commands: bool) {
        self.last_cut = 0.0;
        self.period_s = if period_s.is_finite() && period_s > 0.0 {
            period_s
        } else {
            0.0
        };
        self.scale = LIMITER_SHARE * if hal_applies_commands { 1.0 } else { 0.5 };
    }
}

/// Share of the configured torque rate the limiter gives the command itself. The rest is
/// headroom for what the limiter cannot predict: the HAL's drive law acts on the motion
/// between the sample and the next one, and its prediction (`q + qd · period`) leaves out the
/// acceleration. A robot braked from 0.5 m/s by the HAL's hold and taken over by a restarted
/// daemon moved a knee's applied torque 11.5 N·m in one cycle with the whole 10 N·m given to
/// the command (tests/tests/safety.rs, kill -9 × omnisteering).
pub const LIMITER_SHARE: f64 = 0.8;

#[cfg(test)]
mod tests {
    use super::*;

    /// An IMU level and at rest (measuring gravity, 9.81 m/s² up).
    static LEVEL_IMU: chiron_ipc_types::Imu = chiron_ipc_types::Imu {
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        angular_velocity: [0.0; 3],
        linear_acceleration: [0.0, 0.0, 9.81],
    };

    /// The input of a 2 ms cycle at HAL time `time_s` (s): joint positions `q` (rad or m),
    /// velocities `qd` and applied torques `tau` (N·m or N), the IMU level and at rest.
    fn level_input<'a>(time_s: f64, q: &'a [f64], qd: &'a [f64], tau: &'a [f64]) -> CycleInput<'a> {
        CycleInput {
            time_s,
            period_s: 0.002,
            q,
            qd,
            tau,
            imu: &LEVEL_IMU,
        }
    }

    fn imp(tau_ff: f64, q_ref: f64, kp: f64, kd: f64) -> JointSetpoint {
        JointSetpoint {
            mode: JointMode::Impedance as u32,
            tau_ff,
            q_ref,
            kp,
            kd,
            ..JointSetpoint::OFF
        }
    }

    #[test]
    fn the_limiter_moves_the_applied_torque_by_at_most_rate_times_period() {
        let mut l = RateLimiter::new(&SafetySettings::defaults());
        l.begin_cycle(0.002, true);
        // the command gets LIMITER_SHARE of rate · period (the rest is headroom for motion)
        let step = DEFAULT_TORQUE_RATE * 0.002 * LIMITER_SHARE;
        assert!(step < DEFAULT_TORQUE_RATE * 0.002);
        // a torque command 100 N·m away from what the HAL applied
        let mut sp = JointSetpoint {
            mode: JointMode::Torque as u32,
            tau_ff: 100.0,
            ..JointSetpoint::OFF
        };
        l.limit(0, &mut sp, 0.0, 0.0, 0.0, 300.0);
        assert!((sp.tau_ff - step).abs() < 1e-12, "{}", sp.tau_ff);
        // an impedance set-point: the predicted drive torque is what is limited
        let mut sp = imp(0.0, 0.1, 1000.0, 10.0); // predicts 100 N·m at q = 0
        l.limit(0, &mut sp, 0.0, 0.0, 50.0, 300.0);
        let applied = joint_effort(&sp, 0.0, 0.0, 300.0);
        assert!((applied - (50.0 + step)).abs() < 1e-9, "{applied}");
        assert_eq!((sp.kp, sp.q_ref), (1000.0, 0.1), "gains untouched");
        // beyond the effort limit: the HAL's clamp does not undo the correction
        let mut sp = imp(0.0, 10.0, 1000.0, 0.0); // 10000 N·m, clamped to 300
        l.limit(0, &mut sp, 0.0, 0.0, -300.0, 300.0);
        let applied = joint_effort(&sp, 0.0, 0.0, 300.0);
        assert!((applied - (-300.0 + step)).abs() < 1e-9, "{applied}");
        // an `Off` set-point ramps down instead of dropping to zero
        let mut sp = JointSetpoint::OFF;
        l.limit(0, &mut sp, 0.0, 0.0, 80.0, 300.0);
        assert_eq!(sp.mode, JointMode::Torque as u32);
        assert!((sp.tau_ff - (80.0 - step)).abs() < 1e-12);
        // within the rate: untouched
        let mut sp = imp(1.0, 0.0, 10.0, 1.0);
        let before = sp;
        l.limit(0, &mut sp, 0.0, 0.0, 0.0, 300.0);
        assert_eq!(sp.tau_ff, before.tau_ff);
        // the HAL did not apply our last command: half the rate this cycle
        l.begin_cycle(0.002, false);
        let mut sp = JointSetpoint {
            mode: JointMode::Torque as u32,
            tau_ff: 100.0,
            ..JointSetpoint::OFF
        };
        l.limit(0, &mut sp, 0.0, 0.0, 0.0, 300.0);
        assert!((sp.tau_ff - step / 2.0).abs() < 1e-12, "{}", sp.tau_ff);
    }

    #[test]
    fn the_hold_starts_from_the_applied_torque_and_brakes_wheels() {
        let cfg = crate::config::DaemonConfig::default();
        let robot = crate::robot::RobotDescription::load(&cfg).unwrap();
        let mut s = SafetySettings::defaults();
        s.hold_ramp_s = 0.3;
        let mut hold = DaemonHold::new(s, &robot.gains, &robot.model);
        let n = robot.joints.len();
        let q: Vec<f64> = robot.homing.iter().map(|h| h.unwrap_or(0.0)).collect();
        let qd = vec![2.0; n];
        let applied: Vec<f64> = (0..n).map(|m| m as f64).collect();
        let input = level_input(1.0, &q, &qd, &applied);
        let mut dy = Dynamics::new(robot.model.clone());
        assert!(dy.update(&input));
        hold.enter(
            HoldCause::AttitudeTrip,
            u32::MAX,
            &input,
            &applied,
            Some(&dy),
        );
        assert!(
            hold.model_feed_forward(),
            "gravity + weight support computed"
        );
        assert!(hold.has_contacts());
        let mut out = vec![JointSetpoint::OFF; n];
        hold.output(0.002, &q, &mut out);
        for m in 0..n {
            let t = joint_effort(&out[m], q[m], qd[m], f64::INFINITY);
            // first cycle: 1/150 of the way from the applied torque
            let full = hold.tau_ff[m];
            let kd = robot.gains[m].1;
            let want = applied[m]
                + (full - applied[m]) / 150.0
                + if robot.gains[m].0 > 0.0 {
                    -kd * 2.0 / 150.0
                } else {
                    0.0
                };
            if robot.gains[m].0 > 0.0 {
                assert!((t - want).abs() < 1e-6, "joint {m}: {t} vs {want}");
            }
        }
        // a wheel's velocity reference comes down at the deceleration, never a lock
        let wheel = (0..n).find(|&m| robot.gains[m].0 == 0.0).expect("a wheel");
        assert_eq!(out[wheel].kp, 0.0);
        assert!((out[wheel].qd_ref - (2.0 - 4.0 * 0.002)).abs() < 1e-12);
        for _ in 0..1000 {
            hold.output(0.002, &q, &mut out);
        }
        assert_eq!(out[wheel].qd_ref, 0.0);
        // after the ramp: full gains at the entry posture
        let leg = (0..n).find(|&m| robot.gains[m].0 > 0.0).unwrap();
        assert_eq!(out[leg].kp, robot.gains[leg].0);
        assert_eq!(out[leg].q_ref, q[leg]);
        assert_eq!(out[leg].tau_ff, hold.tau_ff[leg]);
        // an active hold is not re-anchored, an idle one is relabelled by a fault
        assert_eq!(hold.cause(), HoldCause::AttitudeTrip);
        hold.clear_fault();
        assert_eq!(hold.cause(), HoldCause::Idle);
        let q2 = vec![0.5; n];
        let input2 = CycleInput { q: &q2, ..input };
        hold.enter(HoldCause::JointFault, 3, &input2, &applied, None);
        assert_eq!((hold.cause(), hold.joint()), (HoldCause::JointFault, 3));
        hold.output(0.002, &q2, &mut out);
        assert_eq!(out[leg].q_ref, q[leg], "posture kept");
    }

    #[test]
    fn the_weight_support_carries_the_robot_at_homing() {
        let cfg = crate::config::DaemonConfig::default();
        let robot = crate::robot::RobotDescription::load(&cfg).unwrap();
        let mut with = DaemonHold::new(SafetySettings::defaults(), &robot.gains, &robot.model);
        let mut s = SafetySettings::defaults();
        s.weight_support = false;
        let mut without = DaemonHold::new(s, &robot.gains, &robot.model);
        let n = robot.joints.len();
        let q: Vec<f64> = robot.homing.iter().map(|h| h.unwrap_or(0.0)).collect();
        let z = vec![0.0; n];
        let input = level_input(0.0, &q, &z, &z);
        let mut dy = Dynamics::new(robot.model.clone());
        assert!(dy.update(&input));
        with.enter(HoldCause::Idle, u32::MAX, &input, &z, Some(&dy));
        without.enter(HoldCause::Idle, u32::MAX, &input, &z, Some(&dy));
        let knee = robot.index_of("knee_pitch_1").unwrap();
        // the knee carries a quarter of the base's weight only with weight support
        assert!(
            (with.tau_ff[knee] - without.tau_ff[knee]).abs() > 20.0,
            "with {} without {}",
            with.tau_ff[knee],
            without.tau_ff[knee]
        );
    }
}
