//! Plausibility checks: inputs that parse and pass validation but are probably
//! wrong (millimetres, quaternion columns in the wrong order, swapped axes, a scene
//! that does not belong to the demonstration). Each check returns findings; the
//! commands print them as one-line warnings, or refuse under `--strict`.
//!
//! The thresholds are deliberately loose: a finding means "no real arm and no real
//! recording looks like this", never "unusual".

use std::fmt;
use std::path::PathBuf;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use teachonce_core::{
    rotation_between, DemoSample, Frame, MotionStats, Pose, Segment, SegmentKind,
};

/// No arm reaches farther than this from its base (the largest industrial arms
/// reach about 3.5 m): a coordinate beyond it is millimetres or another frame.
pub const MAX_PLAUSIBLE_REACH_M: f32 = 5.0;
/// No tool guided by a person moves faster than this (cobots cap the tool at
/// 1-4 m/s); faster means the positions are not metres.
pub const MAX_PLAUSIBLE_SPEED_M_S: f32 = 10.0;
/// A wrist turned by hand does not exceed this; a faster flip between two samples
/// means broken or mis-ordered quaternions.
pub const MAX_PLAUSIBLE_ANGULAR_SPEED_RAD_S: f32 = 10.0;
/// The smallest single-step rotation counted as a flip (below it, timing jitter
/// alone can make the angular speed look large).
pub const MIN_FLIP_RAD: f32 = 0.5;
/// The scene's start (the tool pose when the demonstration began) and the first
/// sample must agree within this distance ...
pub const START_POSITION_TOLERANCE_M: f32 = 0.05;
/// ... and this angle.
pub const START_ORIENTATION_TOLERANCE_RAD: f32 = 0.175;
/// An adapted trajectory whose peak speed exceeds the demonstration's by more
/// than this factor is reported.
pub const MAX_PLAUSIBLE_SPEED_RATIO: f32 = 3.0;

/// Which check a finding comes from (stable names, for tests and `--json`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Check {
    /// Coordinates or speeds that look like millimetres.
    Units,
    /// Quaternion columns that look like `x,y,z,w` under a `w,x,y,z` header.
    QuaternionOrder,
    /// A rotation between two samples faster than a wrist turns.
    QuaternionFlip,
    /// The scene's start does not match the demonstration's first sample.
    StartMismatch,
    /// An object of the scene that the demonstration never comes near.
    ObjectNotApproached,
    /// An adapted peak speed far above the demonstration's.
    SpeedRatio,
}

impl Check {
    /// The stable name of the check.
    pub fn name(self) -> &'static str {
        match self {
            Check::Units => "units",
            Check::QuaternionOrder => "quaternion-order",
            Check::QuaternionFlip => "quaternion-flip",
            Check::StartMismatch => "start-mismatch",
            Check::ObjectNotApproached => "object-not-approached",
            Check::SpeedRatio => "speed-ratio",
        }
    }
}

/// One suspicious property of an input, with what to do about it.
#[derive(Clone, Debug, PartialEq)]
pub struct Finding {
    /// The check that found it.
    pub check: Check,
    /// What was found (names the row, column or object).
    pub message: String,
    /// The likely fix.
    pub fix: String,
}

impl fmt::Display for Finding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}; fix: {}", self.message, self.fix)
    }
}

/// A finding and the file it is about.
#[derive(Clone, Debug, PartialEq)]
pub struct Warning {
    /// The file.
    pub file: PathBuf,
    /// What was found.
    pub finding: Finding,
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.file.display(), self.finding)
    }
}

/// The findings about one file, located.
pub fn located(
    file: &std::path::Path,
    findings: Vec<Finding>,
) -> impl Iterator<Item = Warning> + '_ {
    findings.into_iter().map(move |finding| Warning {
        file: file.to_path_buf(),
        finding,
    })
}

fn finding(check: Check, message: String, fix: &str) -> Finding {
    Finding {
        check,
        message,
        fix: fix.to_string(),
    }
}

fn max_coordinate(points: impl Iterator<Item = [f32; 3]>) -> f32 {
    points
        .flat_map(IntoIterator::into_iter)
        .fold(0.0_f32, |m, c| m.max(c.abs()))
}

/// The demonstration alone: units (reach and speed), quaternion order, flips.
/// `line_of(j)` gives the file line of sample `j` for the messages.
pub fn check_demo(demo: &[DemoSample], line_of: impl Fn(usize) -> usize) -> Vec<Finding> {
    let mut findings = Vec::new();
    let reach = max_coordinate(demo.iter().map(|s| s.pose.position));
    let mut peak_speed = 0.0_f32;
    let mut flip: Option<(usize, f32, f32)> = None;
    for (j, pair) in demo.windows(2).enumerate() {
        let [a, b] = pair else { continue };
        let dt = b.t - a.t;
        if dt.is_nan() || dt <= 0.0 {
            continue;
        }
        let step = (b.pose.point() - a.pose.point()).norm();
        peak_speed = peak_speed.max(step / dt);
        if let (Ok(qa), Ok(qb)) = (a.pose.try_rotation(), b.pose.try_rotation()) {
            let angle = rotation_between(&qa, &qb).norm();
            if flip.is_none()
                && angle > MIN_FLIP_RAD
                && angle / dt > MAX_PLAUSIBLE_ANGULAR_SPEED_RAD_S
            {
                flip = Some((j + 1, angle, dt));
            }
        }
    }
    if reach > MAX_PLAUSIBLE_REACH_M || peak_speed > MAX_PLAUSIBLE_SPEED_M_S {
        findings.push(finding(
            Check::Units,
            format!(
                "columns x,y,z: positions reach {reach:.3} m from the base and the tool moves at up to {peak_speed:.1} m/s; that looks like millimetres, not metres"
            ),
            "convert the positions to metres (divide by 1000)",
        ));
    }
    if let Some(order) = quaternion_order_suspicion(demo) {
        findings.push(order);
    }
    if let Some((j, angle, dt)) = flip {
        findings.push(finding(
            Check::QuaternionFlip,
            format!(
                "line {}: columns qw,qx,qy,qz: the tool turns by {:.0} degrees in {:.3} s ({:.0} rad/s), faster than a wrist is turned by hand",
                line_of(j),
                angle.to_degrees(),
                dt,
                angle / dt
            ),
            "check the quaternion columns and their order (w,x,y,z) and the time column",
        ));
    }
    findings
}

/// Read as `x,y,z,w` although the header says `w,x,y,z`, the true `w` lands in the
/// `qz` column: a `qw` column near 0 with a `qz` column near ±1 on every sample
/// (the tool pointing straight up, turned half round) is what that looks like.
/// (A tool pointing down, `qw` near 0 with `qx` or `qy` near ±1, is common and
/// not suspicious.)
fn quaternion_order_suspicion(demo: &[DemoSample]) -> Option<Finding> {
    let all = |f: &dyn Fn(&Pose) -> bool| !demo.is_empty() && demo.iter().all(|s| f(&s.pose));
    let suspicious = all(&|p| p.orientation[0].abs() < 0.1 && p.orientation[3].abs() > 0.9);
    suspicious.then(|| {
        finding(
            Check::QuaternionOrder,
            "columns qw,qx,qy,qz: qw is near 0 and qz near ±1 on every row, as when x,y,z,w quaternions are read under a w,x,y,z header".to_string(),
            "check the column order; if the file is x,y,z,w, name the columns qx,qy,qz,qw in the header",
        )
    })
}

fn quaternion(wxyz: [f32; 4]) -> Option<UnitQuaternion<f32>> {
    let [w, x, y, z] = wxyz;
    let q = nalgebra::Quaternion::new(w, x, y, z);
    (q.norm() > 0.5).then(|| UnitQuaternion::from_quaternion(q))
}

fn angle_between(a: [f32; 4], b: [f32; 4]) -> Option<f32> {
    Some(rotation_between(&quaternion(a)?, &quaternion(b)?).norm())
}

/// The scene's start (at learning, the tool pose when the demonstration began)
/// against the demonstration's first sample, with a diagnosis where one fits:
/// quaternion columns in `x,y,z,w` order, or the `x` and `y` columns swapped.
pub fn check_start(first: &DemoSample, start: &Pose) -> Vec<Finding> {
    let mut findings = Vec::new();
    let p = first.pose.position;
    let distance = (Point3::from(p) - start.point()).norm();
    if distance > START_POSITION_TOLERANCE_M {
        let swapped = Vector3::new(p[1], p[0], p[2]) - start.point().coords;
        let fix = if swapped.norm() < 0.2 * START_POSITION_TOLERANCE_M {
            "the demonstration's x and y columns look swapped (swapped, the first sample sits on the start): check the header"
        } else {
            "use the scene recorded with this demonstration, or set its start to the first sample's pose"
        };
        findings.push(finding(
            Check::StartMismatch,
            format!(
                "the scene's start is {distance:.3} m from the demonstration's first sample (more than {START_POSITION_TOLERANCE_M} m)"
            ),
            fix,
        ));
    }
    let [w, x, y, z] = first.pose.orientation;
    if let Some(angle) = angle_between(first.pose.orientation, start.orientation) {
        if angle > START_ORIENTATION_TOLERANCE_RAD {
            // The columns as the file would hold x,y,z,w under a w,x,y,z header.
            let reordered = [z, w, x, y];
            let order_fits = angle_between(reordered, start.orientation)
                .is_some_and(|a| a < 0.2 * START_ORIENTATION_TOLERANCE_RAD);
            let (check, fix) = if order_fits {
                (
                    Check::QuaternionOrder,
                    "the quaternion columns look like x,y,z,w under a w,x,y,z header (read so, the first sample matches the start): name them qx,qy,qz,qw",
                )
            } else {
                (
                    Check::StartMismatch,
                    "use the scene recorded with this demonstration, or set its start to the first sample's pose",
                )
            };
            findings.push(finding(
                check,
                format!(
                    "the scene's start orientation is {:.0} degrees from the demonstration's first sample",
                    angle.to_degrees()
                ),
                fix,
            ));
        }
    }
    findings
}

/// Positions of a scene (objects, start) beyond any arm's reach: millimetres.
pub fn check_scene_units<'a>(
    positions: impl Iterator<Item = (&'a str, [f32; 3])>,
    mut radii: impl Iterator<Item = (&'a str, f32)>,
) -> Vec<Finding> {
    let mut findings = Vec::new();
    if let Some((name, p)) = positions
        .map(|(n, p)| (n, p, max_coordinate(core::iter::once(p))))
        .filter(|(_, _, m)| *m > MAX_PLAUSIBLE_REACH_M)
        .map(|(n, p, _)| (n, p))
        .next()
    {
        findings.push(finding(
            Check::Units,
            format!(
                "{name}: position [{}, {}, {}] is beyond any arm's reach ({MAX_PLAUSIBLE_REACH_M} m); that looks like millimetres, not metres",
                p[0], p[1], p[2]
            ),
            "write the scene in metres (divide by 1000)",
        ));
    }
    if let Some((name, r)) = radii.find(|(_, r)| *r > 0.5 * MAX_PLAUSIBLE_REACH_M) {
        findings.push(finding(
            Check::Units,
            format!("{name}: radius {r} m is larger than a workspace; that looks like millimetres"),
            "write the radius in metres",
        ));
    }
    findings
}

/// Objects of the demonstration's scene that the demonstration never comes near
/// (no sample within the object's `d_max`, so no segment uses it). Frame 0 is the
/// start and is never reported.
pub fn check_objects_approached(
    demo: &[DemoSample],
    frames: &[Frame],
    segments: &[Segment],
) -> Vec<Finding> {
    let used = |i: usize| {
        segments.iter().any(|s| match s.kind {
            SegmentKind::Object { frame } => usize::from(frame) == i,
            SegmentKind::Transfer { .. } => false,
        })
    };
    frames
        .iter()
        .enumerate()
        .skip(1)
        .filter(|(i, _)| !used(*i))
        .map(|(_, frame)| {
            let closest = demo
                .iter()
                .map(|s| (s.pose.point() - frame.pose.point()).norm())
                .fold(f32::INFINITY, f32::min);
            finding(
                Check::ObjectNotApproached,
                format!(
                    "object `{}` (kind `{}`) is never approached: the demonstration comes no nearer than {:.3} m to it (d_max {:.3} m), so the program does not use it",
                    frame.name, frame.kind, closest, frame.d_max
                ),
                "remove it from the scene, or check that the scene belongs to this demonstration (units, frame, x/y columns)",
            )
        })
        .collect()
}

/// An adapted trajectory's peaks against the demonstration's.
pub fn check_adapted_speed(demo: &MotionStats, adapted: &MotionStats) -> Vec<Finding> {
    let ratio = adapted.ratio_to(demo).peak_speed;
    if ratio > MAX_PLAUSIBLE_SPEED_RATIO {
        vec![finding(
            Check::SpeedRatio,
            format!(
                "the adapted peak speed {:.3} m/s is x{ratio:.1} the demonstration's {:.3} m/s",
                adapted.peak_speed, demo.peak_speed
            ),
            "check the scene's units (metres) and poses; to move farther at the demonstrated speed, let time scaling slow it down (--max-speed)",
        )]
    } else {
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f32, position: [f32; 3], orientation: [f32; 4]) -> DemoSample {
        DemoSample {
            t,
            pose: Pose {
                position,
                orientation,
            },
            gripper: 0.0,
        }
    }

    const DOWN: [f32; 4] = [0.0, 1.0, 0.0, 0.0];

    fn line(j: usize) -> usize {
        j + 2
    }

    fn straight(scale: f32, orientation: [f32; 4]) -> Vec<DemoSample> {
        (0..100)
            .map(|k| {
                let k = k as f32;
                sample(
                    k * 0.01,
                    [scale * (0.4 + 0.002 * k), scale * 0.1, scale * 0.3],
                    orientation,
                )
            })
            .collect()
    }

    #[test]
    fn a_plausible_demonstration_has_no_finding() {
        assert!(check_demo(&straight(1.0, DOWN), line).is_empty());
        let demo = straight(1.0, DOWN);
        assert!(check_start(&demo[0], &demo[0].pose).is_empty());
    }

    #[test]
    fn millimetres_are_found() {
        let f = check_demo(&straight(1000.0, DOWN), line);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].check, Check::Units);
        assert!(f[0].message.contains("millimetres"), "{}", f[0]);
    }

    #[test]
    fn xyzw_order_is_found_with_and_without_a_start() {
        // The true orientation is (about) the identity: x,y,z,w = 0,0,0,1.
        let real = [0.999, 0.02, -0.03, 0.0];
        let n = real.iter().map(|c: &f32| c * c).sum::<f32>().sqrt();
        let real = real.map(|c| c / n);
        let [w, x, y, z] = real;
        let demo = straight(1.0, [x, y, z, w]);
        let f = check_demo(&demo, line);
        assert!(f.iter().any(|f| f.check == Check::QuaternionOrder), "{f:?}");
        // RAIL-like downward tool: only the start can tell.
        let real = [-0.0106, -0.7629, 0.6452, 0.0400];
        let [w, x, y, z] = real;
        let demo = straight(1.0, [x, y, z, w]);
        assert!(check_demo(&demo, line).is_empty());
        let start = Pose {
            position: demo[0].pose.position,
            orientation: real,
        };
        let f = check_start(&demo[0], &start);
        assert_eq!(f.len(), 1, "{f:?}");
        assert_eq!(f[0].check, Check::QuaternionOrder);
    }

    #[test]
    fn a_flip_names_its_line() {
        let mut demo = straight(1.0, DOWN);
        demo[50].pose.orientation = [0.0, 0.0, 1.0, 0.0];
        let f = check_demo(&demo, line);
        assert!(
            f.iter()
                .any(|f| f.check == Check::QuaternionFlip && f.message.starts_with("line 52:")),
            "{f:?}"
        );
    }

    #[test]
    fn a_far_start_and_swapped_axes_are_told_apart() {
        let demo = straight(1.0, DOWN);
        let mut start = demo[0].pose;
        start.position[0] += 0.6;
        let f = check_start(&demo[0], &start);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].check, Check::StartMismatch);
        assert!(f[0].message.contains("0.600 m"), "{}", f[0]);
        let mut swapped = demo[0];
        swapped.pose.position.swap(0, 1);
        let f = check_start(&swapped, &demo[0].pose);
        assert!(f[0].fix.contains("swapped"), "{}", f[0]);
    }

    #[test]
    fn scene_units_and_speed_ratio() {
        let f = check_scene_units(
            [("cube", [500.0, -200.0, 25.0])].into_iter(),
            [("cube", 25.0)].into_iter(),
        );
        assert_eq!(f.len(), 2);
        assert!(check_scene_units(
            [("cube", [0.5, -0.2, 0.025])].into_iter(),
            [("cube", 0.025)].into_iter()
        )
        .is_empty());
        let demo = MotionStats {
            peak_speed: 0.38,
            ..MotionStats::default()
        };
        let fast = MotionStats {
            peak_speed: 509.0,
            ..MotionStats::default()
        };
        assert_eq!(check_adapted_speed(&demo, &fast).len(), 1);
        assert!(check_adapted_speed(&demo, &demo).is_empty());
    }
}
