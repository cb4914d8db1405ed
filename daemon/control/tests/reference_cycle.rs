//! The control cycle against reference outputs recorded from the implementation before the
//! speed-up of issue 17 (general-purpose nalgebra eigensolvers and SVD, dense 6×n_v leg
//! Jacobians): the faster path must give the same joint torques, leg wrenches, modal
//! stiffnesses, contact forces and attitude offsets within 1e-9 relative.
//!
//! The fixture `tests/fixtures/reference_cycle.txt` was written by this very test, with
//! `CHIRON_WRITE_REFERENCE_CYCLE=1 cargo test -p chiron-control --test reference_cycle`, on
//! the old solvers: first at commit 87df903 ("bench: chirond bench cycle --stages …", before
//! any change of the numerics), then again at the integration commit 8a12d22, which has the
//! control law's limits of issue 11 (non-negative contact forces over the legs in contact,
//! soft joint limits, the steering-following orientation reference, no controller-side rate
//! limiter) but still the old nalgebra eigensolvers, SVD and dense Jacobians — the law meant
//! to change there, the numerics not.
//! Rewriting it later would compare the code with itself: don't, unless the control law is
//! meant to change (and say so in the commit).
//!
//! The contact forces differ most (≈1e-10 relative at some recorded cycles): where two
//! singular values of the 6×4 contact matrix nearly coincide, the old SVD (nalgebra's) left
//! a residual ‖A F − g_fb‖ of up to 2.5e-6 N, while the 4×4 route of `eigen::pinv_solve`
//! leaves 3e-13 N — the reference is the less accurate of the two there.

mod common;

use common::rig_with_attitude;

use std::fmt::Write as _;
use std::path::PathBuf;

use chiron_control::impedance::ImpedanceGains;
use chiron_control::suspension::CycleInput;
use nalgebra::{UnitQuaternion, Vector3, Vector6};

/// Cycles run; every `RECORD_EVERY`-th is recorded (the warm-started solvers carry state from
/// cycle to cycle, so every cycle runs).
const CYCLES: usize = 400;
const RECORD_EVERY: usize = 8;
/// Relative tolerance of the issue: results equal to the old ones within 1e-9.
const REL_TOL: f64 = 1e-9;

fn fixture() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/reference_cycle.txt"
    ))
}

/// One recorded cycle: named vectors.
type Record = Vec<(String, Vec<f64>)>;

/// Runs the scripted trajectory and returns the recorded cycles. The trajectory moves every
/// joint (different frequencies), the base orientation and velocity, changes gains (one leg
/// with unequal damping ratios), steps a reference, drives, with the attitude controller on.
fn run() -> Vec<Record> {
    let mut r = rig_with_attitude(true);
    let (q0, mut v) = (r.q.clone(), r.v.clone());
    let mut q = q0.clone();
    r.ctrl.set_drive_velocity(0.3, 0.1, 0.2).unwrap();
    let mut out = Vec::new();
    let dt = 0.002;
    for k in 0..CYCLES {
        let t = k as f64 * dt;
        if k == 50 {
            r.ctrl
                .set_leg_offset(0, Vector3::new(0.0, 0.0, 0.05))
                .unwrap();
        }
        if k == 120 {
            r.ctrl
                .set_leg_gains(
                    2,
                    ImpedanceGains {
                        stiffness: Vector6::new(4000.0, 6000.0, 1500.0, 500.0, 800.0, 300.0),
                        damping_ratio: Vector6::new(0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
                    },
                )
                .unwrap();
        }
        if k == 200 {
            r.ctrl
                .step_leg_offset(1, Vector3::new(0.02, -0.01, -0.03))
                .unwrap();
        }
        for i in 7..q.len() {
            let w = 2.0 + 0.37 * i as f64;
            let a = 0.05 * (1.0 + (i % 3) as f64);
            q[i] = q0[i] + a * (w * t).sin();
            v[i - 1] = a * w * (w * t).cos();
        }
        let base_rpy = (0.03 * (3.0 * t).sin(), -0.02 * (2.0 * t).sin(), 0.1 * t);
        let quat = UnitQuaternion::from_euler_angles(base_rpy.0, base_rpy.1, base_rpy.2);
        q[3] = quat.i;
        q[4] = quat.j;
        q[5] = quat.k;
        q[6] = quat.w;
        q[2] = q0[2] + 0.01 * (5.0 * t).sin();
        for i in 0..6 {
            v[i] = 0.05 * ((1.0 + i as f64) * t).cos();
        }
        let input = CycleInput {
            q: q.as_slice(),
            v: v.as_slice(),
            imu_orientation: quat,
            imu_angular_velocity: Vector3::new(v[3], v[4], v[5]),
        };
        r.data.update(&r.model, q.as_slice(), v.as_slice()).unwrap();
        let tel = *r
            .ctrl
            .cycle(&r.model, &mut r.data, &input, &mut r.tau)
            .unwrap();
        if k % RECORD_EVERY == RECORD_EVERY - 1 {
            let mut rec: Record = vec![("tau".into(), r.tau.clone())];
            for (i, l) in tel.legs.iter().enumerate() {
                rec.push((format!("wrench{i}"), l.wrench.iter().copied().collect()));
                rec.push((
                    format!("pose_error{i}"),
                    l.pose_error.iter().copied().collect(),
                ));
                // modal stiffnesses as a set: their order is the solver's
                let mut kw: Vec<f64> = l.k_omega.iter().copied().collect();
                kw.sort_by(f64::total_cmp);
                rec.push((format!("k_omega{i}"), kw));
                rec.push((
                    format!("attitude{i}"),
                    vec![l.attitude.dz, l.attitude.dz_dot, l.attitude.dz_ddot],
                ));
            }
            rec.push((
                "contact_fz".into(),
                tel.legs.iter().map(|l| l.contact_fz).collect(),
            ));
            out.push(rec);
        }
    }
    out
}

fn write(records: &[Record]) -> String {
    let mut s = String::new();
    for (k, rec) in records.iter().enumerate() {
        for (name, vals) in rec {
            write!(s, "{k} {name}").unwrap();
            for v in vals {
                write!(s, " {v:e}").unwrap();
            }
            s.push('\n');
        }
    }
    s
}

fn parse(text: &str) -> Vec<Record> {
    let mut out: Vec<Record> = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        let k: usize = it.next().unwrap().parse().unwrap();
        let name = it.next().unwrap().to_string();
        let vals: Vec<f64> = it
            .map(|x| {
                x.parse()
                    .unwrap_or_else(|e| panic!("fixture line {}: {e}", n + 1))
            })
            .collect();
        if out.len() <= k {
            out.push(Vec::new());
        }
        out[k].push((name, vals));
    }
    out
}

#[test]
fn cycle_matches_reference_outputs() {
    let got = run();
    if std::env::var_os("CHIRON_WRITE_REFERENCE_CYCLE").is_some() {
        std::fs::create_dir_all(fixture().parent().unwrap()).unwrap();
        std::fs::write(fixture(), write(&got)).unwrap();
        eprintln!("wrote {}", fixture().display());
    }
    let text = std::fs::read_to_string(fixture()).expect("the reference fixture is in the repo");
    let want = parse(&text);
    assert_eq!(got.len(), want.len(), "recorded cycles");
    let mut worst = (0.0f64, String::new());
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g.len(), w.len());
        for ((gn, gv), (wn, wv)) in g.iter().zip(w) {
            assert_eq!(gn, wn);
            assert_eq!(gv.len(), wv.len(), "{gn}");
            // relative to the vector's magnitude (a zero entry of a non-zero vector is
            // compared at the vector's scale)
            let scale = wv.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-300);
            for (i, (a, b)) in gv.iter().zip(wv).enumerate() {
                let rel = (a - b).abs() / scale;
                if rel > worst.0 {
                    worst = (rel, format!("record {k} {gn}[{i}]: {a:e} vs {b:e}"));
                }
                assert!(
                    rel <= REL_TOL,
                    "record {k} {gn}[{i}]: {a:e} vs reference {b:e} (rel {rel:e})"
                );
            }
        }
    }
    eprintln!("largest relative difference: {:e} ({})", worst.0, worst.1);
}
