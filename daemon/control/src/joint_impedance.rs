//! Joint impedance for the joints no leg task owns (upper body at its homing posture), with
//! gains from a `motor_pd`-style table whose keys are joint names or glob patterns
//! (`hip_yaw_*: [3000, 30]`, as in CENTAURO's `centauro.yaml`).

use glob::Pattern;

/// One row of a gain table: pattern → (kp N·m/rad, kd N·m·s/rad).
#[derive(Clone, Debug)]
pub struct GainRule {
    /// The key as written (joint name or glob pattern).
    pub key: String,
    pattern: Pattern,
    /// Stiffness kp (N·m/rad).
    pub kp: f64,
    /// Damping kd (N·m·s/rad).
    pub kd: f64,
}

/// An ordered gain table: exact names win over patterns, then the first matching pattern.
#[derive(Clone, Debug, Default)]
pub struct JointGainTable {
    rules: Vec<GainRule>,
}

impl JointGainTable {
    /// Builds the table from `(key, kp, kd)` rows in file order.
    /// Errors name the bad key (invalid glob, negative or non-finite gain).
    pub fn new<I, S>(rows: I) -> Result<Self, String>
    where
        I: IntoIterator<Item = (S, f64, f64)>,
        S: Into<String>,
    {
        let mut rules = Vec::new();
        for (key, kp, kd) in rows {
            let key = key.into();
            let pattern = Pattern::new(&key)
                .map_err(|e| format!("motor_pd key `{key}`: bad pattern: {e}"))?;
            if !(kp.is_finite() && kp >= 0.0 && kd.is_finite() && kd >= 0.0) {
                return Err(format!(
                    "motor_pd key `{key}`: gains must be finite and >= 0"
                ));
            }
            rules.push(GainRule {
                key,
                pattern,
                kp,
                kd,
            });
        }
        Ok(Self { rules })
    }

    /// The rows, in file order.
    pub fn rules(&self) -> &[GainRule] {
        &self.rules
    }

    /// Gains (kp, kd) for `joint`: an exact key first, else the first matching pattern.
    pub fn lookup(&self, joint: &str) -> Option<(f64, f64)> {
        self.rules
            .iter()
            .find(|r| r.key == joint)
            .or_else(|| self.rules.iter().find(|r| r.pattern.matches(joint)))
            .map(|r| (r.kp, r.kd))
    }
}

/// Joint-space impedance `τ = kp (q_ref − q) + kd (q̇_ref − q̇)` on a subset of joints
/// (indices into the actuated joint vector). Preallocated; `compute` allocates nothing.
#[derive(Clone, Debug)]
pub struct JointImpedance {
    /// Actuated-joint indices this controller owns.
    pub joints: Vec<usize>,
    /// Stiffness per owned joint (N·m/rad).
    pub kp: Vec<f64>,
    /// Damping per owned joint (N·m·s/rad).
    pub kd: Vec<f64>,
    /// Position reference per owned joint (rad), e.g. the homing posture.
    pub q_ref: Vec<f64>,
    /// Velocity reference per owned joint (rad/s), e.g. a wheel speed; zero by default.
    pub qd_ref: Vec<f64>,
}

impl JointImpedance {
    /// Resolves gains for each `(index, name)` from the table; a joint no rule matches is an
    /// error naming it. References start at zero: set them with [`hold`](Self::hold).
    pub fn new(joints: &[(usize, &str)], table: &JointGainTable) -> Result<Self, String> {
        let mut out = Self {
            joints: Vec::with_capacity(joints.len()),
            kp: Vec::with_capacity(joints.len()),
            kd: Vec::with_capacity(joints.len()),
            q_ref: vec![0.0; joints.len()],
            qd_ref: vec![0.0; joints.len()],
        };
        for (idx, name) in joints {
            let (kp, kd) = table
                .lookup(name)
                .ok_or_else(|| format!("joint `{name}`: no motor_pd gain matches it"))?;
            out.joints.push(*idx);
            out.kp.push(kp);
            out.kd.push(kd);
        }
        Ok(out)
    }

    /// Sets every owned joint's reference from the full actuated position vector `q` (rad).
    pub fn hold(&mut self, q: &[f64]) {
        for (r, &j) in self.q_ref.iter_mut().zip(&self.joints) {
            if let Some(v) = q.get(j) {
                *r = *v;
            }
        }
    }

    /// Adds the joint-impedance torque `kp (q_ref − q) + kd (q̇_ref − q̇)` of the owned joints
    /// to `tau` (actuated, N·m). Indices outside the slices are skipped.
    pub fn compute(&self, q: &[f64], qd: &[f64], tau: &mut [f64]) {
        for (k, &j) in self.joints.iter().enumerate() {
            if let (Some(qj), Some(qdj)) = (q.get(j), qd.get(j))
                && let Some(t) = tau.get_mut(j)
            {
                *t += self.kp[k] * (self.q_ref[k] - qj) + self.kd[k] * (self.qd_ref[k] - qdj);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> JointGainTable {
        JointGainTable::new([
            ("hip_yaw_*", 3000.0, 30.0),
            ("j_arm*_1", 500.0, 10.0),
            ("torso_yaw", 1000.0, 30.0),
            ("j_wheel_*", 0.0, 30.0),
            ("j_wheel_2", 0.0, 5.0),
        ])
        .unwrap()
    }

    #[test]
    fn glob_lookup() {
        let t = table();
        assert_eq!(t.lookup("hip_yaw_3"), Some((3000.0, 30.0)));
        assert_eq!(t.lookup("j_arm2_1"), Some((500.0, 10.0)));
        assert_eq!(t.lookup("torso_yaw"), Some((1000.0, 30.0)));
        assert_eq!(t.lookup("j_wheel_2"), Some((0.0, 5.0))); // exact beats pattern
        assert_eq!(t.lookup("j_wheel_1"), Some((0.0, 30.0)));
        assert_eq!(t.lookup("neck_yaw"), None);
        assert!(JointGainTable::new([("a[", 1.0, 1.0)]).is_err());
        assert!(JointGainTable::new([("a", -1.0, 1.0)]).is_err());
    }

    #[test]
    fn impedance_torque() {
        let t = table();
        let mut ji = JointImpedance::new(&[(0, "torso_yaw"), (2, "j_arm1_1")], &t).unwrap();
        ji.hold(&[0.1, 9.0, -0.2]);
        let mut tau = [0.0; 3];
        // torso: 1000·(0.1 − 0.0) − 30·0.5 = 85; arm: 500·(−0.2 − 0.0) − 10·(−1) = −90
        ji.compute(&[0.0, 0.0, 0.0], &[0.5, 0.0, -1.0], &mut tau);
        assert!((tau[0] - 85.0).abs() < 1e-12 && tau[1] == 0.0 && (tau[2] + 90.0).abs() < 1e-12);
        assert!(
            JointImpedance::new(&[(0, "neck_yaw")], &t)
                .unwrap_err()
                .contains("neck_yaw")
        );
    }
}
