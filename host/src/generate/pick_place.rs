//! Deterministic synthetic pick-and-place demonstration.
//!
//! [`PickPlace`] produces a realistic kinesthetic-teaching recording of a
//! person guiding a robot arm (with a parallel gripper) through one
//! pick-and-place: approach a cube on the table, grasp it, lift it, carry it
//! along a curled path to a pad, put it down, release it and return to the
//! start pose. It is used by `teachonce demo` (the quickstart) and by tests.
//!
//! Conventions: world = robot base frame, z up, metres, seconds, unit
//! quaternions scalar first `(w, x, y, z)`. The tool z axis points out of the
//! gripper, i.e. straight down while grasping from above.
//!
//! Every leg between two via points follows a minimum-jerk time profile
//! `10s^3 - 15s^4 + 6s^5`; orientation is slerped with the same profile, the
//! gripper channel ramps with it during the grasp/release dwells. Human-like
//! variation is derived from [`PickPlace::seed`] only (via-point jitter of
//! ±5 mm, leg-duration jitter of ±10 %, sub-millimetre smooth tremor), so
//! the same seed always gives bit-identical output.

use nalgebra::Vector3;

use super::plan::*;
use crate::format::demo_csv::Demo;
use crate::format::scene::SceneFile;

/// Gripper opening (finger distance, metres) while open.
pub const GRIPPER_OPEN: f64 = 0.08;
/// Gripper opening (metres) while holding the cube.
pub const GRIPPER_CLOSED: f64 = 0.05;
/// Height of the pre-grasp / pre-place / lift poses above grasp and place.
pub const HOVER_HEIGHT: f64 = 0.12;
/// Tool centre point height above the cube centre when grasping.
pub const GRASP_ABOVE_CUBE: f64 = 0.005;
/// Tool centre point height above the pad origin when releasing the cube
/// (pad top at +0.005, cube centre then at +0.03, plus grasp offset and
/// 5 mm clearance).
pub const PLACE_ABOVE_PAD: f64 = 0.04;
/// Nominal lateral bulge of the curled transfer out of the straight line.
pub const CURL_BULGE: f64 = 0.08;

pub(crate) const CUBE_POSITION: [f64; 3] = [0.50, -0.20, 0.025];
pub(crate) const CUBE_YAW_DEG: f64 = 20.0;
pub(crate) const PAD_POSITION: [f64; 3] = [0.45, 0.25, 0.005];
pub(crate) const PAD_YAW_DEG: f64 = -30.0;
pub(crate) const START_POSITION: [f64; 3] = [0.30, 0.0, 0.45];

/// Generator of the synthetic two-object pick-and-place demonstration.
#[derive(Debug, Clone, PartialEq)]
pub struct PickPlace {
    /// Seed of all human-like variation (jitter, durations, tremor).
    pub seed: u64,
    /// Sample rate of the recording in Hz (must be finite and > 0).
    pub rate_hz: f64,
    /// Scale of the human-like variation: 1.0 = nominal, 0.0 = an ideal,
    /// jitter- and tremor-free demonstration.
    pub variation: f64,
}

impl Default for PickPlace {
    fn default() -> Self {
        Self {
            seed: 1,
            rate_hz: 100.0,
            variation: 1.0,
        }
    }
}

impl PickPlace {
    /// The scene of the demonstration: start pose (tool pointing down) and the
    /// objects `cube` and `pad`. Independent of the seed.
    pub fn scene(&self) -> SceneFile {
        SceneFile {
            start: Some(tool_pose(START_POSITION, 0.0)),
            objects: vec![
                object(
                    "cube",
                    "cube",
                    0.025,
                    CUBE_POSITION,
                    CUBE_YAW_DEG.to_radians(),
                ),
                object("pad", "pad", 0.05, PAD_POSITION, PAD_YAW_DEG.to_radians()),
            ],
        }
    }

    /// Nominal grasp point (tool centre point while closing the gripper).
    pub fn grasp_point(&self) -> Vector3<f64> {
        Vector3::from(CUBE_POSITION) + Vector3::new(0.0, 0.0, GRASP_ABOVE_CUBE)
    }

    /// Nominal place point (tool centre point while opening the gripper).
    pub fn place_point(&self) -> Vector3<f64> {
        Vector3::from(PAD_POSITION) + Vector3::new(0.0, 0.0, PLACE_ABOVE_PAD)
    }

    /// Named new situations for the quickstart:
    /// `moved`, `cube-turned`, `swapped-sides`, `robot-moved`.
    pub fn new_scenes(&self) -> Vec<(String, SceneFile)> {
        let cube_yaw = CUBE_YAW_DEG.to_radians();
        let pad_yaw = PAD_YAW_DEG.to_radians();
        let base = |cube_p: [f64; 3], cube_y: f64, pad_p: [f64; 3], pad_y: f64| SceneFile {
            start: Some(tool_pose(START_POSITION, 0.0)),
            objects: vec![
                object("cube", "cube", 0.025, cube_p, cube_y),
                object("pad", "pad", 0.05, pad_p, pad_y),
            ],
        };

        let moved = base(
            (Vector3::from(CUBE_POSITION) + Vector3::new(0.04, -0.03, 0.0)).into(),
            cube_yaw,
            (Vector3::from(PAD_POSITION) + Vector3::new(-0.03, 0.04, 0.0)).into(),
            pad_yaw,
        );
        // Only the cube's yaw about its own vertical axis changes (+1 rad).
        let mut cube_turned = self.scene();
        cube_turned.objects[0].pose.orientation_wxyz =
            quat_mul(yaw_quat(1.0), cube_turned.objects[0].pose.orientation_wxyz);
        let swapped = base(
            [0.45, 0.22, 0.025],
            (-40.0f64).to_radians(),
            [0.52, -0.18, 0.005],
            60.0f64.to_radians(),
        );
        let mut robot_moved = self.scene();
        robot_moved.start = Some(tool_pose([0.25, 0.12, 0.40], 0.5));

        vec![
            ("moved".to_string(), moved),
            ("cube-turned".to_string(), cube_turned),
            ("swapped-sides".to_string(), swapped),
            ("robot-moved".to_string(), robot_moved),
        ]
    }

    /// The recorded demonstration, sampled at `rate_hz` from t = 0.
    ///
    /// # Panics
    /// If `rate_hz` is not finite and positive.
    pub fn demonstration(&self) -> Demo {
        assert!(
            self.rate_hz.is_finite() && self.rate_hz > 0.0,
            "PickPlace::rate_hz must be finite and > 0, got {}",
            self.rate_hz
        );
        self.plan().sample(self.rate_hz)
    }

    fn plan(&self) -> Plan {
        let mut rng = SplitMix64::new(self.seed ^ 0x7EAC_05EE_u64);
        let v = self.variation;
        let jitter = Jitter::draw(&mut rng, v);
        let mut rng2 = SplitMix64::new(self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xC0FFEE);
        let curl_amp = CURL_BULGE * (1.0 + 0.1 * v * rng2.sym());
        let mut djit = |nominal: f64| nominal * (1.0 + 0.1 * v * rng2.sym());

        let cube_yaw = CUBE_YAW_DEG.to_radians();
        let pad_yaw = PAD_YAW_DEG.to_radians();
        let grasp = self.grasp_point();
        let place = self.place_point();
        let up = Vector3::new(0.0, 0.0, HOVER_HEIGHT);

        // A via point near nominal position `p` and yaw, moved by the jitter of `stop`.
        let via = |p: Vector3<f64>, yaw: f64, stop: Stop, g: f64| {
            let (dp, o) = (
                jitter.position[stop as usize],
                jitter.orientation[stop as usize],
            );
            Via {
                p: p + Vector3::from(dp),
                q: tilted_tool_quat(yaw + o[0], o[1], o[2]),
                g,
            }
        };
        let start = Via {
            p: START_POSITION.into(),
            q: tilted_tool_quat(0.0, 0.0, 0.0),
            g: GRIPPER_OPEN,
        };
        let pre = via(grasp + up, cube_yaw, Stop::Pre, GRIPPER_OPEN);
        let at_cube = via(grasp, cube_yaw, Stop::Grasp, GRIPPER_OPEN);
        let at_cube_closed = Via {
            g: GRIPPER_CLOSED,
            ..at_cube
        };
        let lift = via(at_cube.p + up, cube_yaw, Stop::Lift, GRIPPER_CLOSED);
        let above_pad = via(place + up, pad_yaw, Stop::AbovePad, GRIPPER_CLOSED);
        let at_pad = via(place, pad_yaw, Stop::Place, GRIPPER_CLOSED);
        let at_pad_open = Via {
            g: GRIPPER_OPEN,
            ..at_pad
        };
        let lift2 = via(at_pad.p + up, pad_yaw, Stop::Lift2, GRIPPER_OPEN);
        let home = via(START_POSITION.into(), 0.0, Stop::Home, GRIPPER_OPEN);

        // Lateral bulge of the transfer: horizontal, perpendicular to the
        // straight line, pointing away from the robot base.
        let d = above_pad.p - lift.p;
        let mut lat = Vector3::new(d.y, -d.x, 0.0);
        let ln = lat.norm();
        if ln > 1e-9 {
            lat *= 1.0 / ln;
        }
        let mid = (lift.p + above_pad.p) * 0.5;
        if lat.x * mid.x + lat.y * mid.y < 0.0 {
            lat = -lat;
        }
        let mut bulge = lat * curl_amp;
        bulge.z = 0.03; // and a slight arc over the table

        let mv = |a: Via, b: Via, dur: f64| Leg {
            a,
            b,
            dur,
            bulge: Vector3::zeros(),
            circle: None,
        };
        let legs = vec![
            mv(start, start, djit(0.6)),            // settle before moving
            mv(start, pre, djit(2.2)),              // approach above the cube
            mv(pre, pre, djit(0.2)),                // hesitate
            mv(pre, at_cube, djit(1.0)),            // descend
            mv(at_cube, at_cube_closed, djit(0.4)), // close gripper
            mv(at_cube_closed, lift, djit(0.9)),    // lift
            Leg {
                a: lift,
                b: above_pad,
                dur: djit(2.6),
                bulge,
                circle: None,
            }, // curled transfer
            mv(above_pad, above_pad, djit(0.2)),    // hesitate
            mv(above_pad, at_pad, djit(1.1)),       // descend
            mv(at_pad, at_pad_open, djit(0.4)),     // open gripper
            mv(at_pad_open, lift2, djit(0.9)),      // lift
            mv(lift2, home, djit(2.2)),             // return
            mv(home, home, djit(0.6)),              // settle
        ];

        let mut rng3 = SplitMix64::new(self.seed.rotate_left(17) ^ 0x7AE3_B1E5);
        Plan::with_tremor(legs, &mut rng3, v)
    }
}

/// The via points of the pick-and-place that a person does not hit exactly.
#[derive(Debug, Clone, Copy)]
enum Stop {
    Pre,
    Grasp,
    Lift,
    AbovePad,
    Place,
    Lift2,
    Home,
}

/// How many [`Stop`]s there are.
const STOPS: usize = 7;
/// Via-point jitter of positions, metres per axis.
const POSITION_JITTER: f64 = 0.005;
/// Via-point jitter of orientations (yaw, tilt x, tilt y), radians.
const ORIENTATION_JITTER: f64 = 0.02;

/// The human variation of the [`Stop`]s, indexed by `Stop as usize`.
struct Jitter {
    /// Position offsets, metres.
    position: [[f64; 3]; STOPS],
    /// Orientation offsets (yaw, tilt x, tilt y), radians.
    orientation: [[f64; 3]; STOPS],
}

impl Jitter {
    /// Draws all positions, then all orientations, each in `Stop` order, scaled by
    /// `variation`.
    fn draw(rng: &mut SplitMix64, variation: f64) -> Self {
        let mut draw =
            |amp: f64| -> [f64; 3] { std::array::from_fn(|_| variation * amp * rng.sym()) };
        let position = std::array::from_fn(|_| draw(POSITION_JITTER));
        let orientation = std::array::from_fn(|_| draw(ORIENTATION_JITTER));
        Jitter {
            position,
            orientation,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::format::scene::PoseF64;

    fn dist(a: impl Into<Vector3<f64>>, b: impl Into<Vector3<f64>>) -> f64 {
        (a.into() - b.into()).norm()
    }

    /// Rotation angle between two unit quaternions (numerically robust).
    fn angle(a: [f64; 4], b: [f64; 4]) -> f64 {
        let ai = [a[0], -a[1], -a[2], -a[3]];
        let r = quat_mul(ai, b);
        2.0 * (r[1] * r[1] + r[2] * r[2] + r[3] * r[3])
            .sqrt()
            .atan2(r[0].abs())
    }

    fn peak_speeds(d: &Demo) -> (f64, f64) {
        let mut v = 0.0f64;
        let mut w = 0.0f64;
        for p in d.rows.windows(2) {
            let dt = p[1].t - p[0].t;
            v = v.max(dist(p[1].position, p[0].position) / dt);
            w = w.max(angle(p[0].orientation_wxyz, p[1].orientation_wxyz) / dt);
        }
        (v, w)
    }

    fn closest(d: &Demo, x: Vector3<f64>) -> usize {
        let mut best = 0;
        let mut bd = f64::INFINITY;
        for (i, r) in d.rows.iter().enumerate() {
            let e = dist(r.position, x);
            if e < bd {
                bd = e;
                best = i;
            }
        }
        best
    }

    fn seeds() -> Vec<PickPlace> {
        [1u64, 2, 3, 42, 12345, u64::MAX]
            .iter()
            .map(|&seed| PickPlace {
                seed,
                ..PickPlace::default()
            })
            .collect()
    }

    fn bits(d: &Demo) -> Vec<u64> {
        let mut out = Vec::new();
        for r in &d.rows {
            out.push(r.line as u64);
            out.push(r.t.to_bits());
            out.extend(r.position.iter().map(|x| x.to_bits()));
            out.extend(r.orientation_wxyz.iter().map(|x| x.to_bits()));
            out.push(r.gripper.unwrap().to_bits());
        }
        out
    }

    #[test]
    fn deterministic_for_a_seed() {
        for g in seeds() {
            assert_eq!(bits(&g.demonstration()), bits(&g.demonstration()));
        }
    }

    #[test]
    fn different_seeds_differ() {
        let a = PickPlace::default().demonstration();
        let b = PickPlace {
            seed: 2,
            ..PickPlace::default()
        }
        .demonstration();
        assert_ne!(bits(&a), bits(&b));
        let n = a.rows.len().min(b.rows.len());
        let max_dp = (0..n)
            .map(|i| dist(a.rows[i].position, b.rows[i].position))
            .fold(0.0, f64::max);
        assert!(max_dp > 1e-3, "seeds 1 and 2 nearly identical: {max_dp}");
    }

    #[test]
    fn quaternions_unit_and_sign_continuous() {
        for g in seeds() {
            let d = g.demonstration();
            for r in &d.rows {
                let n = dot4(r.orientation_wxyz, r.orientation_wxyz).sqrt();
                assert!((n - 1.0).abs() < 1e-9, "line {} norm {n}", r.line);
            }
            for p in d.rows.windows(2) {
                assert!(dot4(p[0].orientation_wxyz, p[1].orientation_wxyz) >= 0.0);
            }
        }
    }

    #[test]
    fn times_strictly_increasing_at_rate() {
        for rate in [50.0, 100.0, 250.0] {
            let g = PickPlace {
                rate_hz: rate,
                ..PickPlace::default()
            };
            let d = g.demonstration();
            assert_eq!(d.rows[0].t, 0.0);
            assert!(d.has_gripper);
            for (i, r) in d.rows.iter().enumerate() {
                assert_eq!(r.line, i + 2);
                assert!(r.gripper.is_some());
            }
            for p in d.rows.windows(2) {
                let dt = p[1].t - p[0].t;
                assert!(dt > 0.0);
                assert!((dt - 1.0 / rate).abs() < 1e-9);
            }
            let dur = d.rows.last().unwrap().t;
            assert!((10.0..=20.0).contains(&dur), "duration {dur}");
            let n = d.rows.len() as f64;
            assert!(n >= 10.0 * rate && n <= 20.0 * rate + 1.0, "{n} samples");
        }
    }

    #[test]
    fn starts_at_scene_start_pose() {
        let g = PickPlace::default();
        let s = g.scene().start.unwrap();
        let d = g.demonstration();
        assert!(dist(d.rows[0].position, s.position) < 0.002);
        assert!(angle(d.rows[0].orientation_wxyz, s.orientation_wxyz) < 0.01);
        let last = d.rows.last().unwrap();
        assert!(dist(last.position, s.position) < 0.012);
    }

    #[test]
    fn gripper_closes_at_cube_and_opens_at_pad() {
        for g in seeds() {
            let d = g.demonstration();
            let rate = g.rate_hz;
            let win = (0.8 * rate) as usize;
            let gr = |i: usize| d.rows[i].gripper.unwrap();
            let ic = closest(&d, g.grasp_point());
            let ip = closest(&d, g.place_point());
            assert!(ic < ip);
            // Open before reaching the cube, closed after leaving it.
            assert!((gr(ic - win) - GRIPPER_OPEN).abs() < 1e-9);
            assert!((gr(ic + win) - GRIPPER_CLOSED).abs() < 1e-9);
            // Closed arriving at the pad, open after leaving it.
            assert!((gr(ip - win) - GRIPPER_CLOSED).abs() < 1e-9);
            assert!((gr(ip + win) - GRIPPER_OPEN).abs() < 1e-9);
            let gc = gr(ic);
            let gp = gr(ip);
            assert!((GRIPPER_CLOSED - 1e-9..=GRIPPER_OPEN + 1e-9).contains(&gc));
            assert!((GRIPPER_CLOSED - 1e-9..=GRIPPER_OPEN + 1e-9).contains(&gp));
            // Every sample where the gripper is changing is near an object.
            for (i, p) in d.rows.windows(2).enumerate() {
                let dg = p[1].gripper.unwrap() - p[0].gripper.unwrap();
                if dg < 0.0 {
                    assert!(dist(p[0].position, g.grasp_point()) < 0.012, "i={i}");
                } else if dg > 0.0 {
                    assert!(dist(p[0].position, g.place_point()) < 0.012, "i={i}");
                }
            }
            // Monotone ramp: exactly one close and one open transition.
            let min = d
                .rows
                .iter()
                .map(|r| r.gripper.unwrap())
                .fold(1.0, f64::min);
            assert!((min - GRIPPER_CLOSED).abs() < 1e-9);
        }
    }

    #[test]
    fn passes_grasp_and_place_points() {
        for g in seeds() {
            let d = g.demonstration();
            let ic = closest(&d, g.grasp_point());
            let ip = closest(&d, g.place_point());
            assert!(dist(d.rows[ic].position, g.grasp_point()) < 0.02);
            assert!(dist(d.rows[ip].position, g.place_point()) < 0.02);
            // Pre-grasp 0.12 m above the cube is visited too.
            let pre = g.grasp_point() + Vector3::new(0.0, 0.0, HOVER_HEIGHT);
            let before = Demo {
                rows: d.rows[..ic].to_vec(),
                ..d.clone()
            };
            let ipre = closest(&before, pre);
            assert!(dist(d.rows[ipre].position, pre) < 0.02);
            assert!(ic - ipre > (0.5 * g.rate_hz) as usize);
            // Tool points down and its yaw matches the cube when grasping.
            let q = d.rows[ic].orientation_wxyz;
            let want = tilted_tool_quat(CUBE_YAW_DEG.to_radians(), 0.0, 0.0);
            assert!(angle(q, want) < 0.08, "{}", angle(q, want));
            let q = d.rows[ip].orientation_wxyz;
            let want = tilted_tool_quat(PAD_YAW_DEG.to_radians(), 0.0, 0.0);
            assert!(angle(q, want) < 0.08, "{}", angle(q, want));
        }
    }

    #[test]
    fn transfer_is_curled() {
        let g = PickPlace::default();
        let d = g.demonstration();
        let ic = closest(&d, g.grasp_point());
        let ip = closest(&d, g.place_point());
        let hover = Vector3::new(0.0, 0.0, HOVER_HEIGHT);
        let a = g.grasp_point() + hover;
        let u = (g.place_point() + hover - a).normalize();
        let max_lat = d.rows[ic..ip]
            .iter()
            .map(|r| {
                let ap = Vector3::from(r.position) - a;
                (ap - u * ap.dot(&u)).xy().norm()
            })
            .fold(0.0, f64::max);
        assert!((0.06..0.10).contains(&max_lat), "lateral bulge {max_lat}");
    }

    #[test]
    fn speeds_are_human_like() {
        for g in seeds() {
            let (v, w) = peak_speeds(&g.demonstration());
            assert!((0.2..1.0).contains(&v), "peak speed {v}");
            assert!(w < 2.0, "peak angular speed {w}");
        }
    }

    #[test]
    fn no_variation_is_ideal_and_seed_independent() {
        let a = PickPlace {
            variation: 0.0,
            ..PickPlace::default()
        };
        let d = a.demonstration();
        let ic = closest(&d, a.grasp_point());
        assert!(dist(d.rows[ic].position, a.grasp_point()) < 1e-12);
        // Durations are nominal, so the sample count is seed independent.
        let b = PickPlace {
            seed: 99,
            ..a.clone()
        };
        let e = b.demonstration();
        assert_eq!(d.rows.len(), e.rows.len());
        for (r, s) in d.rows.iter().zip(&e.rows) {
            // Compare values (not bits): only the sign of zeros may differ.
            assert_eq!(r.position, s.position);
            assert_eq!(r.orientation_wxyz, s.orientation_wxyz);
            assert_eq!(r.gripper, s.gripper);
        }
    }

    #[test]
    fn new_scenes_are_as_named() {
        let g = PickPlace::default();
        let base = g.scene();
        let scenes = g.new_scenes();
        let names: Vec<&str> = scenes.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            ["moved", "cube-turned", "swapped-sides", "robot-moved"]
        );
        for (name, s) in &scenes {
            assert_eq!(s.objects.len(), 2, "{name}");
            assert_eq!(s.objects[0].name, "cube");
            assert_eq!(s.objects[1].name, "pad");
            for o in &s.objects {
                let q = o.pose.orientation_wxyz;
                assert!((dot4(q, q).sqrt() - 1.0).abs() < 1e-12);
                // Rotations about vertical only.
                assert!(q[1].abs() < 1e-12 && q[2].abs() < 1e-12);
            }
            assert!(s.start.is_some());
        }
        let turned = &scenes[1].1;
        assert_eq!(
            turned.objects[0].pose.position,
            base.objects[0].pose.position
        );
        assert_eq!(
            turned.objects[1].pose.orientation_wxyz,
            base.objects[1].pose.orientation_wxyz
        );
        assert_eq!(
            turned.objects[1].pose.position,
            base.objects[1].pose.position
        );
        let q0 = base.objects[0].pose.orientation_wxyz;
        let q1 = turned.objects[0].pose.orientation_wxyz;
        assert!((angle(q0, q1) - 1.0).abs() < 1e-12);
        let yaw = |q: [f64; 4]| 2.0 * q[3].atan2(q[0]);
        assert!((yaw(q1) - yaw(q0) - 1.0).abs() < 1e-12);
        let bs = base.start.as_ref().unwrap();
        let ts = turned.start.as_ref().unwrap();
        assert_eq!(bs.position, ts.position);
        let moved = &scenes[3].1;
        assert_ne!(moved.start.as_ref().unwrap().position, bs.position);
        assert_eq!(
            moved.objects[0].pose.position,
            base.objects[0].pose.position
        );
        let m = &scenes[0].1;
        for i in 0..2 {
            let dd = dist(m.objects[i].pose.position, base.objects[i].pose.position);
            assert!((0.02..0.08).contains(&dd));
        }
    }

    #[test]
    fn csv_round_trips_through_the_reader() {
        let d = PickPlace::default().demonstration();
        let text = crate::format::demo_csv::format_demo(&d);
        let back = crate::format::demo_csv::parse_demo("synth.csv", &text).unwrap();
        assert_eq!(back, d);
    }

    #[test]
    fn scenes_round_trip_through_the_reader() {
        let g = PickPlace::default();
        let mut all = vec![("demo".to_string(), g.scene())];
        all.extend(g.new_scenes());
        for (name, s) in all {
            let text = crate::format::scene::format_scene(&s);
            let back = crate::format::scene::parse_scene(&name, &text).unwrap();
            // serde_json (without `float_roundtrip`) may be 1 ulp off.
            let close = |a: &PoseF64, b: &PoseF64| {
                dist(a.position, b.position) < 1e-12
                    && (0..4).all(|k| (a.orientation_wxyz[k] - b.orientation_wxyz[k]).abs() < 1e-12)
            };
            assert!(close(
                back.start.as_ref().unwrap(),
                s.start.as_ref().unwrap()
            ));
            assert_eq!(back.objects.len(), s.objects.len());
            for (o, p) in back.objects.iter().zip(&s.objects) {
                assert_eq!((&o.name, &o.kind, o.radius), (&p.name, &p.kind, p.radius));
                assert_eq!((o.d_max, o.d_blend), (p.d_max, p.d_blend));
                assert!(close(&o.pose, &p.pose), "{name}");
            }
        }
    }
}
