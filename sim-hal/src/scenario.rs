//! Terrains and disturbances of a simulated experiment (YAML files in `config/scenarios/`,
//! selected by name; random terrains take a seed).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use std::path::{Path, PathBuf};

use crate::SimError;

/// One scenario file: a terrain and optional disturbances.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// The ground the robot stands on.
    pub terrain: Terrain,
    /// External wrenches on the base.
    #[serde(default)]
    pub disturbances: Vec<Disturbance>,
    /// Lift the robot and lock its base in the air (thesis §4.1, Fig. 4.1a: "robot lifted"):
    /// the base is welded to the world at its spawn pose raised by `lift_height` (a MuJoCo weld
    /// equality), the legs move freely.
    #[serde(default)]
    pub fixed_base: bool,
    /// Height the base is raised by when `fixed_base`, m.
    #[serde(default = "default_lift")]
    pub lift_height: f64,
}

fn default_lift() -> f64 {
    0.4
}

/// The terrain kinds of the thesis's experiments.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum Terrain {
    /// A flat ground plane at z = 0.
    Flat,
    /// Random boxes on flat ground (thesis §4.2): `count` boxes placed and oriented at random in
    /// an `area` (x × y, m) starting `x_start` m ahead of the robot, each protruding at most
    /// `max_protrusion` m (the wheel radius, 0.124 m) above the ground.
    Rough {
        /// Number of boxes (thesis: 100).
        count: usize,
        /// Area (length along x, width along y), m (thesis: 10 × 4).
        area: [f64; 2],
        /// Distance from the world origin to the area's rear edge along x, m.
        x_start: f64,
        /// Range of box half sizes (min, max), m.
        half_size: [f64; 2],
        /// Maximum height above the ground of any box point, m.
        max_protrusion: f64,
        /// Maximum tilt of a box about x and y, rad (yaw is uniform).
        max_tilt: f64,
    },
    /// One box under each wheel whose top follows eq. 4.1,
    /// g(t) = A sin(2π f t − φ_i) − p (thesis §4.3).
    MovingBlocks {
        /// Amplitude A, m.
        amplitude: f64,
        /// Frequency f, Hz.
        frequency: f64,
        /// Phase offset φ_i per wheel (leg order 1..4), rad.
        phase: [f64; 4],
        /// Position offset p, m (g = −p on the sine's zero crossing).
        offset: f64,
        /// Half size of each block's top face (x, y), m.
        half_size: [f64; 2],
        /// Simulation time at which eq. 4.1's clock starts, s (0 by default): before it every
        /// block rests at ground level, so the robot is put down and homed on still blocks and
        /// the controller can be running when they start to move (§4.3).
        #[serde(default)]
        start: f64,
    },
    /// A raised platform of `height` m under one side (roll step, legs on +y) or under the front
    /// (pitch step, legs on +x) of the robot (thesis §5.4.1: 0.125 m).
    Step {
        /// `roll` (left side raised) or `pitch` (front raised).
        axis: StepAxis,
        /// Platform height, m.
        height: f64,
    },
    /// A ramp rising along +x with `slope` rad, starting `x_start` m ahead, `length` m long,
    /// followed by a flat top.
    Ramp {
        /// Slope angle, rad.
        slope: f64,
        /// Where the ramp leaves the ground along x, m.
        x_start: f64,
        /// Length of the inclined part (along its surface), m.
        length: f64,
    },
    /// The two-lane course of the thesis's laboratory (chapter 6, §6.1, Fig. 6.1), built from
    /// [`lab_course_boxes`]: a large bump on the left lane, a ramp on the right lane into a
    /// row of bricks with gaps (while the left lane has two smaller bumps), then two small
    /// drops ("jumps") on the right. The dimensions are this project's reading of the text.
    LabCourse,
}

/// Which side a [`Terrain::Step`] raises.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum StepAxis {
    /// The +y side (legs on the left) stands on the platform: a roll step.
    Roll,
    /// The +x side (front legs) stands on the platform: a pitch step.
    Pitch,
}

/// An external wrench on the base, applied at the base's centre of mass in the world frame.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Disturbance {
    /// Force, world frame, N.
    #[serde(default)]
    pub force: [f64; 3],
    /// Torque, world frame, N·m.
    #[serde(default)]
    pub torque: [f64; 3],
    /// Simulated time at which it starts, s.
    pub start_s: f64,
    /// How long it lasts, s.
    pub duration_s: f64,
}

impl Disturbance {
    /// True while the wrench acts at simulated time `t` (s).
    pub fn active(&self, t: f64) -> bool {
        t >= self.start_s && t < self.start_s + self.duration_s
    }
}

/// One static box of a generated terrain, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TerrainBox {
    /// Centre, m.
    pub pos: [f64; 3],
    /// Orientation, unit quaternion (w, x, y, z) — MuJoCo's order.
    pub quat: [f64; 4],
    /// Half sizes, m.
    pub half_size: [f64; 3],
}

impl Scenario {
    /// Flat ground, no disturbance (the built-in default).
    pub fn flat() -> Self {
        Scenario {
            terrain: Terrain::Flat,
            disturbances: Vec::new(),
            fixed_base: false,
            lift_height: default_lift(),
        }
    }

    /// Loads `<dir>/<name>.yaml`; an unknown name is an error that lists the known ones.
    pub fn load(dir: &Path, name: &str) -> Result<Self, SimError> {
        let valid = !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        let path = dir.join(format!("{name}.yaml"));
        if !valid || !path.is_file() {
            return Err(SimError::UnknownScenario {
                name: name.to_string(),
                dir: dir.to_path_buf(),
                known: Self::list(dir),
            });
        }
        Self::from_file(&path)
    }

    /// Reads a scenario file.
    pub fn from_file(path: &Path) -> Result<Self, SimError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| SimError::Io(path.to_path_buf(), e))?;
        Self::from_yaml(&text, path)
    }

    /// Parses scenario text (`path` names it in errors) and checks the values the terrain is
    /// built from (a rough terrain's area, sizes, heights and tilt: finite, not negative; at
    /// most [`MAX_ROUGH_BOXES`] boxes), so that a bad file is an error, not a panic while the
    /// boxes are drawn (found by fuzzing: a negative area panicked in the random sampler).
    pub fn from_yaml(text: &str, path: &Path) -> Result<Self, SimError> {
        let s: Scenario =
            serde_yaml::from_str(text).map_err(|e| SimError::Yaml(path.to_path_buf(), e))?;
        if let Terrain::Rough {
            count,
            area,
            x_start,
            half_size,
            max_protrusion,
            max_tilt,
        } = s.terrain
        {
            let bad = |what: &str| {
                Err(SimError::Config(format!(
                    "{}: terrain rough: {what}",
                    path.display()
                )))
            };
            if count > MAX_ROUGH_BOXES {
                return bad(&format!("count {count} is above {MAX_ROUGH_BOXES}"));
            }
            if !area.iter().all(|v| v.is_finite() && *v >= 0.0) {
                return bad(&format!("area {area:?} must be finite and >= 0, m"));
            }
            if !x_start.is_finite() {
                return bad(&format!("x_start {x_start} must be finite, m"));
            }
            if !half_size.iter().all(|v| v.is_finite() && *v > 0.0) {
                return bad(&format!(
                    "half_size {half_size:?} must be finite and > 0, m"
                ));
            }
            if !(max_protrusion.is_finite() && max_protrusion >= 0.0) {
                return bad(&format!(
                    "max_protrusion {max_protrusion} must be finite and >= 0, m"
                ));
            }
            if !(max_tilt.is_finite() && max_tilt >= 0.0) {
                return bad(&format!("max_tilt {max_tilt} must be finite and >= 0, rad"));
            }
        }
        Ok(s)
    }

    /// Names of the scenarios in `dir` (file stems of `*.yaml`), sorted.
    pub fn list(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let p: PathBuf = e.path();
                (p.extension().is_some_and(|x| x == "yaml"))
                    .then(|| p.file_stem()?.to_str().map(str::to_string))
                    .flatten()
            })
            .collect();
        names.sort();
        names
    }
}

/// Most boxes a rough terrain may have (the thesis's field has 100).
pub const MAX_ROUGH_BOXES: usize = 10_000;

/// The boxes of a rough terrain for `seed`: same seed → same boxes (ChaCha8, portable).
/// Each box's highest point is at most `max_protrusion` above the ground (thesis §4.2).
pub fn rough_boxes(terrain: &Terrain, seed: u64) -> Vec<TerrainBox> {
    let Terrain::Rough {
        count,
        area,
        x_start,
        half_size,
        max_protrusion,
        max_tilt,
    } = *terrain
    else {
        return Vec::new();
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (hmin, hmax) = (
        half_size[0].min(half_size[1]),
        half_size[0].max(half_size[1]),
    );
    (0..count)
        .map(|_| {
            let hs = [
                rng.random_range(hmin..=hmax),
                rng.random_range(hmin..=hmax),
                rng.random_range(hmin..=hmax),
            ];
            let x = x_start + rng.random_range(0.0..=area[0]);
            let y = rng.random_range(-area[1] / 2.0..=area[1] / 2.0);
            let roll = rng.random_range(-max_tilt..=max_tilt);
            let pitch = rng.random_range(-max_tilt..=max_tilt);
            let yaw = rng.random_range(-std::f64::consts::PI..=std::f64::consts::PI);
            let quat = quat_from_rpy(roll, pitch, yaw);
            let r = rot_from_quat(&quat);
            // Vertical half-extent of the rotated box: sum_i |R[2][i]| h_i.
            let extent: f64 = (0..3).map(|i| r[2][i].abs() * hs[i]).sum();
            let top = rng.random_range(0.2 * max_protrusion..=max_protrusion);
            TerrainBox {
                pos: [x, y, top - extent],
                quat,
                half_size: hs,
            }
        })
        .collect()
}

/// Lateral centre of the left lane (+y) of the lab course, m: under the left wheels (the
/// simulated robot's wheels stand at y = ±0.35 m in its homing posture).
pub const LAB_LANE_Y_M: f64 = 0.35;

/// Half width of a lab-course lane across the driving direction, m (lanes 0.4 m wide, a 0.3 m
/// free strip between them under the base).
pub const LAB_LANE_HALF_WIDTH_M: f64 = 0.2;

/// Where the lab course's features begin along x, m (1 m ahead of the robot's start, like
/// the rough field).
pub const LAB_X_START_M: f64 = 1.0;

/// World x of the right lane's two drops ("jumps") of the lab course, m: from the brick
/// height (0.10 m) to 0.05 m, and from 0.05 m to the ground (§6.2: the contact spike of
/// Fig. 6.5 is "during the in-air phase of the jump following the brick section").
pub const LAB_JUMPS_X_M: [f64; 2] = [4.35, 4.8];

/// A box whose top face starts at (`x0`, `z0`) and runs `length` m along x with `slope` rad
/// (positive rises), `thick` m thick below it, across lane centre `y` (half width
/// [`LAB_LANE_HALF_WIDTH_M`]).
fn slab(x0: f64, z0: f64, slope: f64, length: f64, y: f64) -> TerrainBox {
    let thick = 0.05;
    let (s, c) = slope.sin_cos();
    let top = [x0 + c * length / 2.0, y, z0 + s * length / 2.0];
    TerrainBox {
        pos: [top[0] + s * thick, y, top[2] - c * thick],
        quat: [(-slope / 2.0).cos(), 0.0, (-slope / 2.0).sin(), 0.0],
        half_size: [length / 2.0, LAB_LANE_HALF_WIDTH_M, thick],
    }
}

/// A flat-topped block from `x0` to `x1` (m) with its top at `height` m, across lane `y`.
fn block(x0: f64, x1: f64, height: f64, y: f64) -> TerrainBox {
    TerrainBox {
        pos: [(x0 + x1) / 2.0, y, height / 2.0],
        quat: [1.0, 0.0, 0.0, 0.0],
        half_size: [(x1 - x0) / 2.0, LAB_LANE_HALF_WIDTH_M, height / 2.0],
    }
}

/// A symmetric bump of `height` m with faces of slope `slope` rad, starting at `x0`.
fn bump(x0: f64, height: f64, slope: f64, y: f64) -> [TerrainBox; 2] {
    let run = height / slope.tan(); // along x, each face
    let face = height / slope.sin(); // along the face
    [
        slab(x0, 0.0, slope, face, y),
        slab(x0 + run, height, -slope, face, y),
    ]
}

/// The boxes of the lab course ([`Terrain::LabCourse`]). The thesis gives no dimensions
/// (§6.1 and Fig. 6.1 describe the layout only; the lab had triangular blocks and bricks, the
/// robot drove at up to 0.5 m/s); these are chosen to fit that description and the robot
/// (wheel radius 0.124 m, wheels at y = ±0.35 m), x from the world origin:
///
/// * left lane (y = +0.35 m): a large bump, 0.12 m high with 15° faces, from x = 1.0 m
///   (to 1.9 m); two smaller bumps, 0.06 m high with 15° faces, from x = 3.0 m and 3.8 m
///   (while the right wheels are on the bricks);
/// * right lane (y = −0.35 m): a ramp rising 10° from x = 1.9 m to 0.10 m (0.58 m long along
///   x), then five bricks 0.20 m long, 0.10 m high with 0.08 m gaps from x = 2.47 m to
///   3.79 m; a platform at brick height to x = 4.35 m; then two drops ([`LAB_JUMPS_X_M`]):
///   onto a 0.05 m platform at x = 4.35 m (the first "jump") and to the ground at x = 4.8 m.
pub fn lab_course_boxes() -> Vec<TerrainBox> {
    let (left, right) = (LAB_LANE_Y_M, -LAB_LANE_Y_M);
    let deg = std::f64::consts::PI / 180.0;
    let mut out = Vec::new();
    out.extend(bump(LAB_X_START_M, 0.12, 15.0 * deg, left));
    out.extend(bump(3.0, 0.06, 15.0 * deg, left));
    out.extend(bump(3.8, 0.06, 15.0 * deg, left));
    // Ramp to the brick height.
    let h = 0.10;
    let slope = 10.0 * deg;
    let ramp_x0 = 1.9;
    out.push(slab(ramp_x0, 0.0, slope, h / slope.sin(), right));
    let mut x = ramp_x0 + h / slope.tan();
    for _ in 0..5 {
        out.push(block(x, x + 0.20, h, right));
        x += 0.28;
    }
    // The last brick ends at x − 0.08; a platform at brick height to the first drop.
    let end = x - 0.08;
    out.push(block(end, LAB_JUMPS_X_M[0], h, right));
    out.push(block(LAB_JUMPS_X_M[0], LAB_JUMPS_X_M[1], 0.05, right));
    out
}

/// Height of a moving block's top at time `t` (s) for phase `phase` (rad), eq. 4.1:
/// g(t) = A sin(2π f t − φ) − p, m. §4.3: "the motion starts from the ground level" and "the
/// phase offset is used to singularly delay the motion of each box": a block rests at its
/// lowest point (−A − p) until 2π f t − φ reaches −π/2, then follows the sine from there. So
/// every block is at ground level when the robot is put down, and a larger phase starts later.
pub fn block_height(amplitude: f64, frequency: f64, phase: f64, offset: f64, t: f64) -> f64 {
    let theta = 2.0 * std::f64::consts::PI * frequency * t - phase;
    if theta < -std::f64::consts::FRAC_PI_2 {
        return -amplitude - offset; // not started yet: resting at the trough
    }
    amplitude * theta.sin() - offset // eq. 4.1
}

/// Unit quaternion (w, x, y, z) of the rotation Rz(yaw)·Ry(pitch)·Rx(roll).
pub fn quat_from_rpy(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// Rotation matrix (rows) of a unit quaternion (w, x, y, z).
pub fn rot_from_quat(q: &[f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = *q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Roll, pitch, yaw (rad, ZYX convention) of a unit quaternion (w, x, y, z).
pub fn rpy_from_quat(q: &[f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = *q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rough() -> Terrain {
        Terrain::Rough {
            count: 100,
            area: [10.0, 4.0],
            x_start: 1.0,
            half_size: [0.05, 0.3],
            max_protrusion: 0.124,
            max_tilt: 0.3,
        }
    }

    #[test]
    fn rough_boxes_never_protrude_more_than_the_wheel_radius() {
        let boxes = rough_boxes(&rough(), 7);
        assert_eq!(boxes.len(), 100);
        for b in &boxes {
            let r = rot_from_quat(&b.quat);
            // Highest corner over all 8 corners.
            let mut top = f64::MIN;
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    for sz in [-1.0, 1.0] {
                        let c = [
                            sx * b.half_size[0],
                            sy * b.half_size[1],
                            sz * b.half_size[2],
                        ];
                        top = top.max(b.pos[2] + r[2][0] * c[0] + r[2][1] * c[1] + r[2][2] * c[2]);
                    }
                }
            }
            assert!(top <= 0.124 + 1e-12, "box top at {top}");
            assert!(top > 0.0);
            assert!(b.pos[0] >= 1.0 && b.pos[0] <= 11.0 && b.pos[1].abs() <= 2.0);
        }
    }

    #[test]
    fn the_lab_course_has_its_described_features() {
        let b = lab_course_boxes();
        // 3 bumps of 2 faces, the ramp, 5 bricks, 2 platforms.
        assert_eq!(b.len(), 14);
        // Lanes under the wheels; nothing under the base's centre line.
        for x in &b {
            assert!((x.pos[1].abs() - LAB_LANE_Y_M).abs() < 1e-12);
            assert!(x.pos[1].abs() - x.half_size[1] > 0.1);
        }
        // Highest point of a box: centre z + vertical half extent.
        let top = |x: &TerrainBox| {
            let r = rot_from_quat(&x.quat);
            x.pos[2] + (0..3).map(|i| r[2][i].abs() * x.half_size[i]).sum::<f64>()
        };
        let left_max = b
            .iter()
            .filter(|x| x.pos[1] > 0.0)
            .map(top)
            .fold(0.0, f64::max);
        let right_max = b
            .iter()
            .filter(|x| x.pos[1] < 0.0)
            .map(top)
            .fold(0.0, f64::max);
        // The slabs' corners reach a little above the faces' meeting line.
        assert!((0.12..0.14).contains(&left_max), "{left_max}");
        assert!((0.10..0.12).contains(&right_max), "{right_max}");
        // Gaps between the bricks (the 5 flat 0.20 m blocks at 0.10 m).
        let mut bricks: Vec<f64> = b
            .iter()
            .filter(|x| x.pos[1] < 0.0 && (x.half_size[0] - 0.10).abs() < 1e-9)
            .map(|x| x.pos[0])
            .collect();
        bricks.sort_by(f64::total_cmp);
        assert_eq!(bricks.len(), 5);
        for w in bricks.windows(2) {
            assert!((w[1] - w[0] - 0.28).abs() < 1e-9);
        }
    }

    #[test]
    fn same_seed_same_boxes_other_seed_other_boxes() {
        assert_eq!(rough_boxes(&rough(), 3), rough_boxes(&rough(), 3));
        assert_ne!(rough_boxes(&rough(), 3), rough_boxes(&rough(), 4));
    }

    #[test]
    fn moving_block_spans_ground_to_25cm() {
        // A = 0.125, p = -0.125, phase pi/2: starts at ground level, peaks at 0.25 m.
        let g = |t| block_height(0.125, 1.0, std::f64::consts::FRAC_PI_2, -0.125, t);
        assert!(g(0.0).abs() < 1e-12);
        assert!((g(0.5) - 0.25).abs() < 1e-12);
    }

    #[test]
    fn a_later_phase_delays_a_block_that_rests_at_ground_level() {
        // φ = π: the block waits a quarter period (0.25 s at 1 Hz) at ground level, then rises
        // like the φ = π/2 block did from t = 0; it never dips below ground.
        use std::f64::consts::{FRAC_PI_2, PI};
        let late = |t| block_height(0.125, 1.0, PI, -0.125, t);
        let first = |t| block_height(0.125, 1.0, FRAC_PI_2, -0.125, t);
        for t in [0.0, 0.1, 0.2, 0.25] {
            assert!(late(t).abs() < 1e-12, "t = {t}: {}", late(t));
        }
        for t in [0.3, 0.5, 0.75, 1.1] {
            assert!((late(t) - first(t - 0.25)).abs() < 1e-12, "t = {t}");
        }
        assert!((0..2000).all(|i| late(i as f64 * 1e-3) >= -1e-12));
    }

    #[test]
    fn rpy_round_trip() {
        let q = quat_from_rpy(0.1, -0.2, 0.3);
        let rpy = rpy_from_quat(&q);
        assert!(
            (rpy[0] - 0.1).abs() < 1e-12
                && (rpy[1] + 0.2).abs() < 1e-12
                && (rpy[2] - 0.3).abs() < 1e-12
        );
    }

    #[test]
    fn disturbance_window() {
        let d = Disturbance {
            force: [1.0, 0.0, 0.0],
            torque: [0.0; 3],
            start_s: 1.0,
            duration_s: 0.5,
        };
        assert!(!d.active(0.99) && d.active(1.0) && d.active(1.49) && !d.active(1.5));
    }
}
