//! Shared helpers and `proptest` generators for the `teachonce-core` tests.
//!
//! * building blocks: [`name`], [`pose`], [`object`], [`Rigid`] (a rigid transform,
//!   computed in `f64`, applied to a [`Pose`] or a [`SceneObject`]);
//! * comparisons: [`angle_between`], [`distance`], [`quat_norm_error`], bit patterns;
//! * generators: [`arb_demo_case`] (smooth random paths through random objects, with
//!   random start and strictly increasing times with random `dt`), [`arb_wild_case`]
//!   (anything finite: random objects anywhere, random thresholds), [`arb_scene`]
//!   (a new, well-separated scene for a case) and [`arb_degenerate_scene`] (objects
//!   moved onto each other, onto the start, vertically above each other, ...).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use proptest::prelude::*;
use teachonce_core::{
    Adapted, DemoSample, Name, Pose, Program, SceneObject, Setpoint, StoredSample,
};

/// The program size used by most tests.
pub type Prog = Program<512, 8, 64>;
/// A small program for the decoding tests.
pub type SmallProg = Program<64, 4, 16>;

/// A fresh, empty, boxed program (programs are stored inline and can be large).
pub fn boxed<const N: usize, const M: usize, const S: usize>() -> Box<Program<N, M, S>> {
    Box::new(Program::new())
}

/// `Name` from a short string (panics if it does not fit: test code only).
pub fn name(s: &str) -> Name {
    Name::try_from(s).expect("name fits in 15 bytes")
}

/// The identity quaternion, `w, x, y, z`.
pub const Q_IDENTITY: [f32; 4] = [1.0, 0.0, 0.0, 0.0];
/// Tool pointing down (rotation of pi about x).
pub const Q_DOWN: [f32; 4] = [0.0, 1.0, 0.0, 0.0];

/// A pose from position and quaternion (`w, x, y, z`).
pub fn pose(position: [f32; 3], orientation: [f32; 4]) -> Pose {
    Pose {
        position,
        orientation,
    }
}

/// A scene object without threshold overrides.
pub fn object(
    name_: &str,
    kind: &str,
    position: [f32; 3],
    orientation: [f32; 4],
    radius: f32,
) -> SceneObject {
    SceneObject {
        name: name(name_),
        kind: name(kind),
        pose: pose(position, orientation),
        radius,
        d_max: None,
        d_blend: None,
    }
}

/// A demo sample.
pub fn sample(t: f32, position: [f32; 3], orientation: [f32; 4], gripper: f32) -> DemoSample {
    DemoSample {
        t,
        pose: pose(position, orientation),
        gripper,
    }
}

/// `f32` quaternion `w, x, y, z` to a normalised `f64` unit quaternion.
pub fn uq(q: [f32; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(
        f64::from(q[0]),
        f64::from(q[1]),
        f64::from(q[2]),
        f64::from(q[3]),
    ))
}

/// `f64` unit quaternion to `f32` `w, x, y, z`, normalised again in `f32`.
pub fn q32(q: &UnitQuaternion<f64>) -> [f32; 4] {
    let c = [q.w as f32, q.i as f32, q.j as f32, q.k as f32];
    let n = c.iter().map(|v| v * v).sum::<f32>().sqrt();
    [c[0] / n, c[1] / n, c[2] / n, c[3] / n]
}

/// `f32` position to `f64` vector.
pub fn v64(p: [f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// Rotation angle (radians, in `[0, pi]`) between two orientations; `q` and `-q`
/// count as the same.
pub fn angle_between(a: [f32; 4], b: [f32; 4]) -> f64 {
    uq(a).angle_to(&uq(b))
}

/// Euclidean distance of two positions.
pub fn distance(a: [f32; 3], b: [f32; 3]) -> f64 {
    (v64(a) - v64(b)).norm()
}

/// `| |q| - 1 |`.
pub fn quat_norm_error(q: [f32; 4]) -> f64 {
    let n: f64 = q.iter().map(|c| f64::from(*c).powi(2)).sum::<f64>().sqrt();
    (n - 1.0).abs()
}

/// All 7 pose components are finite and the quaternion is unit within `tol`.
pub fn pose_ok(p: &Pose, tol: f64) -> bool {
    p.position
        .iter()
        .chain(p.orientation.iter())
        .all(|c| c.is_finite())
        && quat_norm_error(p.orientation) < tol
}

/// The bit pattern of a pose.
pub fn pose_bits(p: &Pose) -> [u32; 7] {
    let mut out = [0u32; 7];
    for (o, c) in out
        .iter_mut()
        .zip(p.position.iter().chain(p.orientation.iter()))
    {
        *o = c.to_bits();
    }
    out
}

/// The bit pattern of a setpoint: time, pose, gripper, segment.
pub fn setpoint_bits(s: &Setpoint) -> (u32, [u32; 7], u32, u16) {
    (
        s.t.to_bits(),
        pose_bits(&s.pose),
        s.gripper.to_bits(),
        s.segment,
    )
}

/// The bit pattern a setpoint reproducing stored sample `s` exactly must have.
pub fn stored_bits(s: &StoredSample) -> (u32, [u32; 7], u32, u16) {
    (
        s.sample.t.to_bits(),
        pose_bits(&s.sample.pose),
        s.sample.gripper.to_bits(),
        s.segment,
    )
}

/// All reproduced samples of an adaptation.
pub fn reproduce<const N: usize, const M: usize, const S: usize>(
    adapted: &Adapted<'_, N, M, S>,
) -> Vec<Setpoint> {
    let mut out = vec![
        Setpoint {
            t: 0.0,
            pose: Pose::IDENTITY,
            gripper: 0.0,
            segment: 0,
        };
        adapted.len()
    ];
    let n = adapted
        .reproduce_into(&mut out)
        .expect("buffer is large enough");
    assert_eq!(n, adapted.len());
    out
}

/// A rigid transform `x -> R x + t`, computed in `f64`.
#[derive(Clone, Copy, Debug)]
pub struct Rigid {
    /// `R`.
    pub rotation: UnitQuaternion<f64>,
    /// `t`.
    pub translation: Vector3<f64>,
}

impl Rigid {
    /// Rotation `angle` about the world's vertical `z`, then translation `t`.
    pub fn yaw(angle: f64, t: [f64; 3]) -> Rigid {
        Rigid::about([0.0, 0.0, 1.0], angle, t)
    }

    /// Rotation `angle` about `axis` (through the origin), then translation `t`.
    pub fn about(axis: [f64; 3], angle: f64, t: [f64; 3]) -> Rigid {
        let axis = nalgebra::Unit::new_normalize(Vector3::from(axis));
        Rigid {
            rotation: UnitQuaternion::from_axis_angle(&axis, angle),
            translation: Vector3::from(t),
        }
    }

    /// `G * point`.
    pub fn apply_point(&self, p: [f32; 3]) -> [f32; 3] {
        let v = self.rotation * v64(p) + self.translation;
        [v.x as f32, v.y as f32, v.z as f32]
    }

    /// `G * pose` (position and orientation).
    pub fn apply(&self, p: &Pose) -> Pose {
        Pose {
            position: self.apply_point(p.position),
            orientation: q32(&(self.rotation * uq(p.orientation))),
        }
    }

    /// The object with `G` applied to its pose.
    pub fn apply_object(&self, o: &SceneObject) -> SceneObject {
        SceneObject {
            pose: self.apply(&o.pose),
            ..o.clone()
        }
    }
}

/// A demonstration and the objects of its scene.
#[derive(Clone, Debug)]
pub struct DemoCase {
    /// The samples.
    pub demo: Vec<DemoSample>,
    /// The scene's objects (frames `1..`).
    pub objects: Vec<SceneObject>,
}

impl DemoCase {
    /// The start pose `f_0` (the first sample's pose).
    pub fn start(&self) -> Pose {
        self.demo[0].pose
    }
}

/// A random unit quaternion (`f64`, not uniform but covering all of SO(3)).
pub fn arb_quat() -> impl Strategy<Value = UnitQuaternion<f64>> {
    prop::array::uniform4(-1.0f64..1.0)
        .prop_filter("quaternion not too short", |c| {
            c.iter().map(|v| v * v).sum::<f64>() > 0.05
        })
        .prop_map(|c| UnitQuaternion::new_normalize(Quaternion::new(c[0], c[1], c[2], c[3])))
}

/// Where a leg of a demonstration goes.
#[derive(Clone, Debug)]
pub enum Target {
    /// Raw object index (taken modulo the number of objects).
    Object(usize),
    /// A free point in the workspace.
    Free([f64; 3]),
}

/// One leg of a demonstration: a smooth transit to a target, then a dwell there.
#[derive(Clone, Debug)]
pub struct Leg {
    /// Where to.
    pub target: Target,
    /// Samples of the transit.
    pub transit: usize,
    /// Height of the arc above the straight line.
    pub lift: f64,
    /// Samples of the dwell (small wiggles at the target).
    pub dwell: usize,
    /// Orientation at the target.
    pub orientation: UnitQuaternion<f64>,
    /// Gripper value from the target on.
    pub gripper: f64,
}

fn arb_leg() -> impl Strategy<Value = Leg> {
    (
        prop_oneof![
            4 => (0usize..8).prop_map(Target::Object),
            1 => prop::array::uniform3(-0.8f64..0.8)
                .prop_map(|p| Target::Free([p[0], p[1], (p[2] + 0.8) * 0.5])),
        ],
        2usize..30,
        0.0f64..0.3,
        0usize..12,
        arb_quat(),
        0.0f64..0.08,
    )
        .prop_map(|(target, transit, lift, dwell, orientation, gripper)| Leg {
            target,
            transit,
            lift,
            dwell,
            orientation,
            gripper,
        })
}

/// The well-separated layout of objects: distinct cells of a 4 x 4 grid with 0.3 m
/// spacing, jittered by at most 0.03 m, on the table (`z` in `[0, 0.1]`); the start
/// is at least 0.35 m above the table.
fn grid_position(cell: usize, jitter: [f64; 3]) -> [f64; 3] {
    [
        -0.45 + 0.3 * (cell % 4) as f64 + 0.03 * jitter[0],
        -0.45 + 0.3 * (cell / 4 % 4) as f64 + 0.03 * jitter[1],
        0.05 + 0.05 * jitter[2],
    ]
}

fn arb_grid_objects(max: usize) -> impl Strategy<Value = Vec<([f64; 3], UnitQuaternion<f64>)>> {
    proptest::sample::subsequence((0..16).collect::<Vec<usize>>(), 1..=max)
        .prop_shuffle()
        .prop_flat_map(|cells| {
            let k = cells.len();
            (
                Just(cells),
                prop::collection::vec(prop::array::uniform3(-1.0f64..1.0), k),
                prop::collection::vec(arb_quat(), k),
            )
        })
        .prop_map(|(cells, jitters, quats)| {
            cells
                .iter()
                .zip(jitters.iter())
                .zip(quats)
                .map(|((c, j), q)| (grid_position(*c, *j), q))
                .collect()
        })
}

fn arb_start() -> impl Strategy<Value = ([f64; 3], UnitQuaternion<f64>)> {
    (-0.5f64..0.5, -0.5f64..0.5, 0.45f64..0.75, arb_quat()).prop_map(|(x, y, z, q)| ([x, y, z], q))
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A uniform number in `[0, 1)` from a seed and an index.
pub fn unit_random(seed: u64, j: u64) -> f64 {
    (splitmix(seed ^ splitmix(j)) >> 11) as f64 / (1u64 << 53) as f64
}

fn f32s(p: [f64; 3]) -> [f32; 3] {
    [p[0] as f32, p[1] as f32, p[2] as f32]
}

/// Builds the samples of a path from `start` through the legs.
pub fn build_path(
    start: ([f64; 3], UnitQuaternion<f64>),
    objects: &[[f64; 3]],
    legs: &[Leg],
    t0: f64,
    dt: f64,
    seed: u64,
) -> Vec<DemoSample> {
    let mut points: Vec<([f64; 3], UnitQuaternion<f64>, f64)> = vec![(start.0, start.1, 0.04)];
    let (mut here, mut q, mut gripper) = (Vector3::from(start.0), start.1, 0.04);
    for leg in legs {
        let target = match leg.target {
            Target::Object(raw) if !objects.is_empty() => {
                let o = objects[raw % objects.len()];
                // Just above the object's origin: well inside every hull.
                Vector3::new(o[0], o[1], o[2] + 0.004)
            }
            Target::Object(_) => here,
            Target::Free(p) => Vector3::from(p),
        };
        for i in 1..=leg.transit {
            let s = i as f64 / leg.transit as f64;
            let smooth = s * s * (3.0 - 2.0 * s);
            let p = here
                + (target - here) * smooth
                + Vector3::z() * (leg.lift * (std::f64::consts::PI * s).sin());
            let qi = q.slerp(&leg.orientation, smooth);
            points.push(([p.x, p.y, p.z], qi, gripper));
        }
        here = target;
        q = leg.orientation;
        gripper = leg.gripper;
        for i in 1..=leg.dwell {
            let a = i as f64;
            let p = here + Vector3::new(0.003 * a.sin(), 0.003 * a.cos(), 0.002 * (0.7 * a).sin());
            points.push(([p.x, p.y, p.z], q, gripper));
        }
    }
    let mut t = t0;
    points
        .iter()
        .enumerate()
        .map(|(j, (p, q, g))| {
            if j > 0 {
                t += dt * (0.5 + unit_random(seed, j as u64));
            }
            DemoSample {
                t: t as f32,
                pose: Pose {
                    position: f32s(*p),
                    orientation: q32(q),
                },
                gripper: *g as f32,
            }
        })
        .collect()
}

const KINDS: [&str; 3] = ["cup", "box", "pad"];

fn make_objects(placed: &[([f64; 3], UnitQuaternion<f64>)], radii: &[f64]) -> Vec<SceneObject> {
    placed
        .iter()
        .zip(radii.iter())
        .enumerate()
        .map(|(i, ((p, q), r))| SceneObject {
            name: name(&format!("obj{i}")),
            kind: name(KINDS[i % KINDS.len()]),
            pose: Pose {
                position: f32s(*p),
                orientation: q32(q),
            },
            radius: *r as f32,
            d_max: None,
            d_blend: None,
        })
        .collect()
}

/// A demonstration: a random start, 1..=`max_objects` well separated objects (radius
/// 1-2.5 cm, so `d_max <= 0.1 m` and every transfer is at least 4 cm long), a smooth
/// path through a random sequence of objects and free points, `t_0` in `[-5, 5)`,
/// `dt` random in `[1, 75]` ms.
pub fn arb_demo_case(max_objects: usize) -> impl Strategy<Value = DemoCase> {
    (
        arb_start(),
        arb_grid_objects(max_objects),
        prop::collection::vec(arb_leg(), 1..7),
        -5.0f64..5.0,
        0.002f64..0.05,
        any::<u64>(),
    )
        .prop_flat_map(|(start, placed, legs, t0, dt, seed)| {
            let k = placed.len();
            (
                Just((start, placed, legs, t0, dt, seed)),
                prop::collection::vec(0.01f64..0.025, k),
            )
        })
        .prop_map(|((start, placed, legs, t0, dt, seed), radii)| {
            let origins: Vec<[f64; 3]> = placed.iter().map(|(p, _)| *p).collect();
            DemoCase {
                demo: build_path(start, &origins, &legs, t0, dt, seed),
                objects: make_objects(&placed, &radii),
            }
        })
}

/// Anything finite: objects anywhere in a 1 m box (possibly close together or near
/// the start), random radii (0 allowed), random per-object and call-level overrides
/// (possibly `d_blend == d_max`, hulls overlapping). Learning may refuse it.
pub fn arb_wild_case() -> impl Strategy<Value = (DemoCase, teachonce_core::LearnConfig)> {
    let obj = (
        prop::array::uniform3(-0.5f64..0.5),
        arb_quat(),
        prop_oneof![Just(0.0f64), 0.0f64..0.2],
        prop::option::weighted(0.3, 0.001f64..0.4),
        prop::option::weighted(0.3, 0.0f64..0.3),
    );
    (
        arb_start(),
        prop::collection::vec(obj, 0..5),
        prop::collection::vec(arb_leg(), 1..6),
        -5.0f64..5.0,
        0.001f64..0.05,
        any::<u64>(),
        prop::option::weighted(0.2, 0.001f64..0.5),
        prop::option::weighted(0.2, 0.0f64..0.5),
        prop_oneof![Just(0.0f32), Just(1.0f32), 0.0f32..3.0],
    )
        .prop_map(
            |(start, objs, legs, t0, dt, seed, call_d_max, call_extra, core_scale)| {
                let placed: Vec<([f64; 3], UnitQuaternion<f64>)> =
                    objs.iter().map(|(p, q, ..)| (*p, *q)).collect();
                let radii: Vec<f64> = objs.iter().map(|o| o.2).collect();
                let mut objects = make_objects(&placed, &radii);
                for (o, (_, _, _, d_max, extra)) in objects.iter_mut().zip(objs.iter()) {
                    o.d_max = d_max.map(|d| d as f32);
                    o.d_blend = match (d_max, extra) {
                        (Some(d), Some(e)) => Some((d + e) as f32),
                        _ => None,
                    };
                }
                let origins: Vec<[f64; 3]> = placed.iter().map(|(p, _)| *p).collect();
                let config = teachonce_core::LearnConfig {
                    d_max: call_d_max.map(|d| d as f32),
                    d_blend: match (call_d_max, call_extra) {
                        (Some(d), Some(e)) => Some((d + e) as f32),
                        _ => None,
                    },
                    core_scale,
                    ..Default::default()
                };
                (
                    DemoCase {
                        demo: build_path(start, &origins, &legs, t0, dt, seed),
                        objects,
                    },
                    config,
                )
            },
        )
}

/// A new scene for `case`: a random start and every object at a random, well
/// separated place with a random orientation (objects listed in a random order).
pub fn arb_scene(case: &DemoCase) -> impl Strategy<Value = (Pose, Vec<SceneObject>)> {
    let objects = case.objects.clone();
    let k = objects.len();
    (
        arb_start(),
        proptest::sample::subsequence((0..16).collect::<Vec<usize>>(), k).prop_shuffle(),
        prop::collection::vec(prop::array::uniform3(-1.0f64..1.0), k),
        prop::collection::vec(arb_quat(), k),
    )
        .prop_map(move |(start, cells, jitters, quats)| {
            let start = Pose {
                position: f32s(start.0),
                orientation: q32(&start.1),
            };
            let scene = objects
                .iter()
                .zip(cells.iter().zip(jitters.iter()).zip(quats.iter()))
                .map(|(o, ((c, j), q))| SceneObject {
                    pose: Pose {
                        position: f32s(grid_position(*c, *j)),
                        orientation: q32(q),
                    },
                    ..o.clone()
                })
                .collect();
            (start, scene)
        })
}

/// How one object of a degenerate scene is placed.
#[derive(Clone, Debug)]
pub struct Placement {
    /// 0 random, 1 onto another object, 2 onto the start, 3 vertically above
    /// another, 4 a tiny offset from another, 5 far away, 6 within 0.2 m of another
    /// (hulls overlapping), 7 unmoved (the demonstration's own pose).
    pub mode: u8,
    /// Raw index of the other object (modulo the count).
    pub other: usize,
    /// A random offset direction / position.
    pub offset: [f64; 3],
    /// Exponent of the tiny offset (`10^-exp`).
    pub exp: i32,
    /// Orientation.
    pub orientation: UnitQuaternion<f64>,
}

/// A new scene for `case` that may be degenerate: objects onto each other, onto the
/// start, vertically above each other (vertical transfer lines), a tiny distance
/// apart, overlapping hulls, far away, or unmoved; the start may be unmoved or on an
/// object.
pub fn arb_degenerate_scene(case: &DemoCase) -> impl Strategy<Value = (Pose, Vec<SceneObject>)> {
    let case = case.clone();
    let k = case.objects.len();
    let placement = (
        0u8..8,
        0usize..8,
        prop::array::uniform3(-1.0f64..1.0),
        1i32..40,
        arb_quat(),
    )
        .prop_map(|(mode, other, offset, exp, orientation)| Placement {
            mode,
            other,
            offset,
            exp,
            orientation,
        });
    (
        arb_start(),
        0u8..4,
        0usize..8,
        prop::collection::vec(placement, k),
    )
        .prop_map(move |(start, start_mode, start_other, placements)| {
            build_degenerate(&case, start, start_mode, start_other, &placements)
        })
}

/// See [`arb_degenerate_scene`].
pub fn build_degenerate(
    case: &DemoCase,
    start: ([f64; 3], UnitQuaternion<f64>),
    start_mode: u8,
    start_other: usize,
    placements: &[Placement],
) -> (Pose, Vec<SceneObject>) {
    let mut start_pose = Pose {
        position: f32s(start.0),
        orientation: q32(&start.1),
    };
    if start_mode == 1 {
        start_pose = case.start();
    }
    let mut scene: Vec<SceneObject> = Vec::new();
    for (i, (o, pl)) in case.objects.iter().zip(placements).enumerate() {
        let other = if i == 0 {
            None
        } else {
            Some(scene[pl.other % i].pose.position)
        };
        let off = v64([
            pl.offset[0] as f32,
            pl.offset[1] as f32,
            pl.offset[2] as f32,
        ]);
        let position: [f32; 3] = match (pl.mode, other) {
            (1, Some(p)) => p,
            (2, _) => start_pose.position,
            (3, Some(p)) => [p[0], p[1], p[2] + (0.6 * pl.offset[2]) as f32],
            (4, Some(p)) => {
                let e = 10f64.powi(-pl.exp);
                [
                    (f64::from(p[0]) + e * off.x) as f32,
                    (f64::from(p[1]) + e * off.y) as f32,
                    (f64::from(p[2]) + e * off.z) as f32,
                ]
            }
            (5, _) => f32s([100.0 * off.x, 100.0 * off.y, 100.0 * off.z]),
            (6, Some(p)) => [
                p[0] + 0.2 * off.x as f32,
                p[1] + 0.2 * off.y as f32,
                p[2] + 0.2 * off.z as f32,
            ],
            (7, _) => o.pose.position,
            _ => f32s([0.6 * off.x, 0.6 * off.y, 0.1 * off.z + 0.05]),
        };
        let orientation = if pl.mode == 7 {
            o.pose.orientation
        } else {
            q32(&pl.orientation)
        };
        scene.push(SceneObject {
            pose: Pose {
                position,
                orientation,
            },
            ..o.clone()
        });
    }
    if start_mode == 2 && !scene.is_empty() {
        start_pose.position = scene[start_other % scene.len()].pose.position;
    }
    (start_pose, scene)
}

/// The `teachonce` binary for the end-to-end tests: `target/<profile>/teachonce`
/// next to the test executable, built with cargo when missing or older than its
/// sources.
pub mod binary {
    use std::ffi::OsStr;
    use std::fs;
    use std::path::{Path, PathBuf};
    use std::process::Command;
    use std::sync::OnceLock;
    use std::time::SystemTime;

    /// The workspace root (the parent of `tests/`).
    pub fn workspace_root() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("tests/ lies in the workspace")
            .to_path_buf()
    }

    /// The newest modification time of `path` or of any file below it (`None` when
    /// nothing there can be read).
    fn newest_mtime(path: &Path) -> Option<SystemTime> {
        let meta = fs::metadata(path).ok()?;
        if meta.is_file() {
            return meta.modified().ok();
        }
        fs::read_dir(path)
            .ok()?
            .filter_map(Result::ok)
            .filter_map(|e| newest_mtime(&e.path()))
            .max()
    }

    /// Whether `bin` exists and is newer than every source of the host and the core.
    fn is_fresh(bin: &Path) -> bool {
        let Some(built) = fs::metadata(bin).and_then(|m| m.modified()).ok() else {
            return false;
        };
        let root = workspace_root();
        ["host/src", "host/Cargo.toml", "core/src", "core/Cargo.toml"]
            .iter()
            .filter_map(|p| newest_mtime(&root.join(p)))
            .all(|source| source <= built)
    }

    /// `target/<profile>/teachonce`, built with cargo when missing or stale.
    pub fn locate_or_build(profile_dir: &Path) -> PathBuf {
        let bin = profile_dir.join(format!("teachonce{}", std::env::consts::EXE_SUFFIX));
        if !is_fresh(&bin) {
            let profile = match profile_dir.file_name().and_then(OsStr::to_str) {
                Some("debug") => "dev",
                Some(name) => name,
                None => panic!("{}: no profile directory", profile_dir.display()),
            };
            let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
            let mut cmd = Command::new(cargo);
            cmd.args([
                "build",
                "-p",
                "teachonce",
                "--bin",
                "teachonce",
                "--profile",
            ])
            .arg(profile)
            .current_dir(workspace_root());
            if let Some(target_dir) = profile_dir.parent() {
                cmd.env("CARGO_TARGET_DIR", target_dir);
            }
            let status = cmd.status().expect("cannot run `cargo build -p teachonce`");
            assert!(status.success(), "`cargo build -p teachonce` failed");
        }
        assert!(bin.is_file(), "{} was not built", bin.display());
        bin
    }

    /// `target/<profile>` of this test executable (`target/<profile>/deps/rail-HASH`).
    pub fn profile_dir() -> PathBuf {
        let exe = std::env::current_exe().expect("path of the test executable");
        exe.parent()
            .and_then(Path::parent)
            .expect("the test executable lies in target/<profile>/deps")
            .to_path_buf()
    }

    /// The binary of this test's profile.
    pub fn teachonce_bin() -> &'static Path {
        static BIN: OnceLock<PathBuf> = OnceLock::new();
        BIN.get_or_init(|| locate_or_build(&profile_dir()))
    }

    /// The optimised binary, whatever this test's profile: the full cross
    /// validation takes about a second with it and minutes unoptimised.
    pub fn teachonce_release_bin() -> &'static Path {
        static BIN: OnceLock<PathBuf> = OnceLock::new();
        BIN.get_or_init(|| {
            let dir = profile_dir();
            let target = dir.parent().expect("target dir");
            locate_or_build(&target.join("release"))
        })
    }
}

/// The Python tools of the tests (cairosvg, the MCAP project's ROS 2 bag writer).
pub mod python {
    use std::path::{Path, PathBuf};
    use std::process::Command;

    /// A Python that imports `module`: CI's venv (`.ci/run` installs
    /// tests/baselines/requirements.txt in tests/baselines/.venv), else a fresh venv
    /// in `scratch` with `packages` from pip; `None` when neither works (no network,
    /// no venv module).
    pub fn python_with(module: &str, packages: &[&str], scratch: &Path) -> Option<PathBuf> {
        let imports = |python: &Path| {
            Command::new(python)
                .args(["-c", &format!("import {module}")])
                .output()
                .is_ok_and(|o| o.status.success())
        };
        let ci = Path::new(env!("CARGO_MANIFEST_DIR")).join("baselines/.venv/bin/python");
        if imports(&ci) {
            return Some(ci);
        }
        let venv = scratch.join("venv");
        let made = Command::new("python3")
            .arg("-m")
            .arg("venv")
            .arg(&venv)
            .output()
            .is_ok_and(|o| o.status.success());
        let python = venv.join("bin/python");
        let installed = made
            && Command::new(&python)
                .args(["-m", "pip", "install", "-q"])
                .args(packages)
                .output()
                .is_ok_and(|o| o.status.success());
        (installed && imports(&python)).then_some(python)
    }
}
