//! `teachonce synth`: the paper's experiment series (Sec. IV-A), generated.
//!
//! **These are not human data.** Each demonstration is a scripted sequence of
//! via points joined by minimum-jerk legs (the building blocks of `generate::plan`),
//! sampled at 100 Hz, with human-like variation drawn from a seeded PRNG, so the
//! same `--seed` always gives the same files, bit for bit. What varies, per
//! demonstration:
//!
//! - via points: contact points (grasp, place, pen on paper, spoon in the bowl)
//!   ±3 mm per axis, free-space points (pre-grasp, lift, hover, return) ±10 mm,
//!   tool orientation ±0.02 rad about each tool axis at every via point;
//! - speed profile: an overall tempo ±12 % per demonstration and every leg's
//!   duration ±10 % on top; free moves take 0.9 s + 2.6 s/m of distance;
//! - path shape: free moves arc upwards by their nominal height ±30 % and sideways
//!   by up to ±2 cm;
//! - tremor: a 0.4 mm / 0.6 Hz sway and a 0.12 mm / 8.5 Hz tremor per axis,
//!   1.5 / 0.4 mrad in orientation (`synth`'s model);
//! - the scene, as a person would set it up: in S1, S2, S3 and S5 the constraints
//!   are the same for all 20 demonstrations (the paper's "the constraints stay the
//!   same"): objects placed within ±3 mm and ±2 deg of yaw, the robot's start
//!   within ±2 mm and ±0.01 rad; S4, S6, S7 draw new poses per demonstration as
//!   the paper describes them; T3, T4, T5 move their objects by up to ±4 cm and
//!   ±25 deg of yaw per demonstration, so that `eval` measures adaptation to changed
//!   scenes, which is what the paper's Experiment 2 shows qualitatively.
//!
//! A real person varies in ways this model does not: hesitations of any length,
//! corrections, different strategies (approach side, wrist choice), slower learning
//! effects over the session, and the coupling of the arm's dynamics. Expect the
//! within-series spread of real demonstrations to be larger.
//!
//! Series (`DIR/TASK/SERIES_dNN.csv` + `.scene.json`, start = first sample):
//! - T1 (grasp, objects: `target`): S1 straight, direct reach to a box in front of
//!   the robot, grasp, small lift; S2 = S1 with start and target rotated 90 deg about
//!   the vertical through their midpoint; S3 = S1 with only the target's yaw turned
//!   by 90 deg; S4 random start (tool down tilted up to 0.5 rad, any yaw) and random
//!   target (on supports up to 0.2 m high, tilted up to 0.35 rad, any yaw).
//! - T2 (pick-and-place, objects: `object`, `destination`): S5 the quickstart's
//!   layout, pick, arched transfer, place, return to the start; S6 = S5 with both
//!   objects relocated on the table and turned to any yaw; S7 = S5 with random 3-D
//!   poses of both objects and of the start.
//! - T3 (objects `pen` in a holder, `target` sheet): pick the pen, transfer, draw an
//!   arrow (shaft, two barbs) with the tip on the sheet, lift, return.
//! - T4 (objects `object`, `destination`): S5's pick-and-place with a horizontal
//!   loop (curl) of 9 cm ±10 % radius in the transfer.
//! - T5 (objects `spoon` in a holder, `bowl`): pick the spoon, transfer, stir three
//!   circles of 3.5 cm ±20 % radius inside the bowl (centre within 1 cm of the
//!   bowl's axis), put the spoon back, return.
//!
//! Objects are grasped from above along their own z axis; of the two grasps a
//! parallel gripper has (yaw and yaw + 180 deg) the one nearer the current tool
//! orientation is taken, as a person would.

use std::f64::consts::PI;

use nalgebra::Vector3;

use crate::format::demo_csv::Demo;
use crate::format::scene::{PoseF64, SceneFile};
use crate::generate::pick_place::{
    CUBE_POSITION, CUBE_YAW_DEG, GRASP_ABOVE_CUBE, GRIPPER_CLOSED, GRIPPER_OPEN, HOVER_HEIGHT,
    PAD_POSITION, PAD_YAW_DEG, PLACE_ABOVE_PAD, START_POSITION,
};
use crate::generate::plan::{
    dot4, object_at, quat_exp, quat_mul, rotate, tilted_tool_quat, yaw_quat, Circle, Leg, Plan,
    SplitMix64, Via,
};

/// `teachonce synth --help`: the generative model in brief.
pub const HELP: &str = "\
Generate the paper's experiment series (Sec. IV-A) as demonstrations with scenes, 20 per series, for `teachonce eval`.

Files: DIR/T1/S1_d01.csv + S1_d01.scene.json ... (S1..S4 in T1, S5..S7 in T2, T3, T4, T5 in their own directories); then run `teachonce eval DIR/T1 DIR/T2`.

Series: S1 straight direct grasp (objects: target); S2 = S1 with start and target rotated 90 deg about up; S3 = S1 with the target turned 90 deg; S4 random 3-D start and target; S5 pick-and-place returning to the start (object, destination); S6 = S5 with objects relocated on the table and turned; S7 = S5 with random 3-D poses of objects and start; T3 pen: draw an arrow on a target; T4 pick-and-place with a curl in the transfer; T5 spoon: stir three circles in a bowl and put the spoon back.

These are NOT human data: scripted via points joined by minimum-jerk legs at 100 Hz, with seeded variation: via points +-3 mm at contacts and +-10 mm in free space, orientation +-0.02 rad, tempo +-12 % per demonstration and +-10 % per leg, arcs +-30 % high and up to +-2 cm sideways, sub-millimetre tremor; scenes placed within +-3 mm / +-2 deg (S1-S3, S5), drawn anew per demonstration (S4, S6, S7) or moved up to +-4 cm / +-25 deg (T3-T5). Real demonstrations vary more. The same --seed gives the same files, bit for bit.";

/// Demonstrations per series, as in the paper.
pub const DEMOS_PER_SERIES: usize = 20;
/// Sample rate of the generated recordings, Hz.
pub const RATE_HZ: f64 = 100.0;

/// One of the paper's experiment series.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Series {
    /// Straight, direct grasp.
    S1,
    /// S1 with the whole scenario rotated 90 deg about up.
    S2,
    /// S1 with the target rotated 90 deg about up.
    S3,
    /// Grasp with arbitrary 3-D poses of robot start and target.
    S4,
    /// Pick-and-place returning to the start.
    S5,
    /// S5 with the objects relocated on the table and turned about up.
    S6,
    /// S5 with arbitrary 3-D poses of objects and start.
    S7,
    /// Drawing an arrow on a target with a pen.
    T3,
    /// Pick-and-place with a curl in the transfer.
    T4,
    /// Stirring with a spoon in a bowl.
    T5,
}

impl Series {
    /// Every series, in order.
    pub const ALL: [Series; 10] = [
        Series::S1,
        Series::S2,
        Series::S3,
        Series::S4,
        Series::S5,
        Series::S6,
        Series::S7,
        Series::T3,
        Series::T4,
        Series::T5,
    ];

    /// The tag, e.g. `S1`: the file name prefix `eval` groups by.
    pub fn tag(self) -> &'static str {
        match self {
            Series::S1 => "S1",
            Series::S2 => "S2",
            Series::S3 => "S3",
            Series::S4 => "S4",
            Series::S5 => "S5",
            Series::S6 => "S6",
            Series::S7 => "S7",
            Series::T3 => "T3",
            Series::T4 => "T4",
            Series::T5 => "T5",
        }
    }

    /// The task (directory) the series belongs to: `T1` .. `T5`.
    pub fn task(self) -> &'static str {
        match self {
            Series::S1 | Series::S2 | Series::S3 | Series::S4 => "T1",
            Series::S5 | Series::S6 | Series::S7 => "T2",
            Series::T3 => "T3",
            Series::T4 => "T4",
            Series::T5 => "T5",
        }
    }

    /// One line on what the series is.
    pub fn title(self) -> &'static str {
        match self {
            Series::S1 => "straight direct grasp",
            Series::S2 => "S1 with the whole scenario rotated 90 deg about up",
            Series::S3 => "S1 with the target rotated 90 deg about up",
            Series::S4 => "grasp, arbitrary 3-D poses of start and target",
            Series::S5 => "pick-and-place returning to the start",
            Series::S6 => "S5 with the objects relocated on the table and turned",
            Series::S7 => "S5 with arbitrary 3-D poses of objects and start",
            Series::T3 => "draw an arrow on a target with a pen",
            Series::T4 => "pick-and-place with a curl in the transfer",
            Series::T5 => "stir with a spoon in a bowl, put the spoon back",
        }
    }

    fn id(self) -> u64 {
        Series::ALL.iter().position(|&s| s == self).unwrap_or(0) as u64
    }

    fn from_tag(text: &str) -> Option<Series> {
        Series::ALL
            .into_iter()
            .find(|s| s.tag().eq_ignore_ascii_case(text))
    }

    /// `S` or `T`: ranges stay within one family.
    fn family(self) -> char {
        if self.task() == "T1" || self.task() == "T2" {
            'S'
        } else {
            'T'
        }
    }
}

const ACCEPTED: &str =
    "accepted: S1..S7, T3..T5, a range such as S1..S7 or T3..T5, or a comma list such as S1,S3,T4";

/// Parses `S1..S7`, `T3..T5`, `S1,S3,T4`, or a mix (`S1..S3,T5`); duplicates are
/// dropped, the order is kept. The error names the bad token.
pub fn parse_series_list(text: &str) -> Result<Vec<Series>, String> {
    let mut out: Vec<Series> = Vec::new();
    for token in text.split(',').map(str::trim) {
        if token.is_empty() {
            return Err(format!("an empty entry in `{text}`; {ACCEPTED}"));
        }
        let one = |t: &str| {
            Series::from_tag(t.trim())
                .ok_or_else(|| format!("`{}` is not a series; {ACCEPTED}", t.trim()))
        };
        let expanded: Vec<Series> = match token.split_once("..") {
            None => vec![one(token)?],
            Some((a, b)) => {
                let (a, b) = (one(a)?, one(b)?);
                if a.family() != b.family() {
                    return Err(format!("`{token}` mixes the S and T series; {ACCEPTED}"));
                }
                if a > b {
                    return Err(format!(
                        "`{token}` runs backwards; write {}..{}",
                        b.tag(),
                        a.tag()
                    ));
                }
                Series::ALL
                    .into_iter()
                    .filter(|s| (a..=b).contains(s))
                    .collect()
            }
        };
        for s in expanded {
            if !out.contains(&s) {
                out.push(s);
            }
        }
    }
    Ok(out)
}

/// One generated demonstration with its scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Generated {
    /// The recording (with gripper channel).
    pub demo: Demo,
    /// The scene during the recording; `start` is the first sample's pose.
    pub scene: SceneFile,
}

/// Independent PRNG stream per (seed, series, demonstration, purpose).
fn stream(seed: u64, parts: &[u64]) -> SplitMix64 {
    let mut state = seed;
    for &p in parts {
        state = SplitMix64::new(state ^ p.wrapping_mul(0xD1B5_4A32_D192_ED03)).next_u64();
    }
    SplitMix64::new(state)
}

const SCENE_STREAM: u64 = 1;
const MOTION_STREAM: u64 = 2;
const TREMOR_STREAM: u64 = 3;

/// Demonstration `index` (0-based) of `series` for `seed`.
pub fn generate(series: Series, seed: u64, index: usize) -> Generated {
    let key = [series.id() + 1, index as u64 + 1];
    let mut scene_rng = stream(seed, &[key[0], key[1], SCENE_STREAM]);
    let mut scene = layout(series, &mut scene_rng);
    let start = scene
        .start
        .clone()
        .unwrap_or_else(|| pose(START_POSITION, down()));
    let mut b = Builder::new(&start, stream(seed, &[key[0], key[1], MOTION_STREAM]));
    let obj = |i: usize| scene.objects.get(i).map(|o| o.pose.clone());
    let (first, second) = (obj(0), obj(1));
    if let (Some(first), Some(second)) = (&first, &second) {
        match series {
            Series::T3 => draw_arrow(&mut b, &start, first, second),
            Series::T5 => stir(&mut b, &start, first, second),
            Series::T4 => pick_and_place(&mut b, &start, first, second, true),
            _ => pick_and_place(&mut b, &start, first, second, false),
        }
    } else if let Some(target) = &first {
        grasp(&mut b, target);
    }
    let mut tremor = stream(seed, &[key[0], key[1], TREMOR_STREAM]);
    let demo = Plan::with_tremor(b.legs, &mut tremor, 1.0).sample(RATE_HZ);
    if let Some(r) = demo.rows.first() {
        scene.start = Some(pose(r.position, r.orientation_wxyz));
    }
    Generated { demo, scene }
}

// ---------------------------------------------------------------------------
// Scenes.

/// Radius of T1's target (a 8 x 5 x 5 cm box).
const TARGET_RADIUS: f64 = 0.04;
/// T1's target: in front of and below the start, turned 20 deg.
const TARGET_POSITION: [f64; 3] = [0.55, -0.15, 0.03];
const TARGET_YAW_DEG: f64 = 20.0;
/// T2's object (the quickstart's cube) and destination (its pad).
const OBJECT_RADIUS: f64 = 0.03;
const DESTINATION_RADIUS: f64 = 0.05;
/// T3: pen standing in a holder (origin: the pen's tip), a sheet to draw on.
const PEN_POSITION: [f64; 3] = [0.55, -0.24, 0.01];
const PEN_RADIUS: f64 = 0.07;
const SHEET_POSITION: [f64; 3] = [0.60, 0.18, 0.005];
const SHEET_RADIUS: f64 = 0.10;
/// T5: spoon standing in a holder (origin: its tip), bowl (origin: its centre).
const SPOON_POSITION: [f64; 3] = [0.55, -0.25, 0.01];
const SPOON_RADIUS: f64 = 0.09;
const BOWL_POSITION: [f64; 3] = [0.60, 0.22, 0.04];
const BOWL_RADIUS: f64 = 0.09;

fn pose(position: [f64; 3], orientation_wxyz: [f64; 4]) -> PoseF64 {
    PoseF64 {
        position,
        orientation_wxyz,
    }
}

/// Tool pointing straight down.
fn down() -> [f64; 4] {
    tilted_tool_quat(0.0, 0.0, 0.0)
}

fn jitter3(rng: &mut SplitMix64, amp: [f64; 3]) -> Vector3<f64> {
    Vector3::new(amp[0] * rng.sym(), amp[1] * rng.sym(), amp[2] * rng.sym())
}

/// The nominal scene of a series with fixed constraints (S1, S2, S3, S5), before
/// placement noise; `None` for the series drawn per demonstration.
pub fn nominal_scene(series: Series) -> Option<SceneFile> {
    let t1 = || SceneFile {
        start: Some(pose(START_POSITION, down())),
        objects: vec![object_at(
            "target",
            "target",
            TARGET_RADIUS,
            pose(TARGET_POSITION, yaw_quat(TARGET_YAW_DEG.to_radians())),
        )],
    };
    match series {
        Series::S1 => Some(t1()),
        Series::S2 => {
            // Rotate start and target about the vertical through their midpoint.
            let mut s = t1();
            let start = s
                .start
                .clone()
                .unwrap_or_else(|| pose(START_POSITION, down()));
            let target = s.objects[0].pose.clone();
            let mut c = (Vector3::from(start.position) + Vector3::from(target.position)) * 0.5;
            c.z = 0.0;
            let q = yaw_quat(PI / 2.0);
            let turn = |p: &PoseF64| {
                pose(
                    (c + rotate(q, Vector3::from(p.position) - c)).into(),
                    quat_mul(q, p.orientation_wxyz),
                )
            };
            s.start = Some(turn(&start));
            s.objects[0].pose = turn(&target);
            Some(s)
        }
        Series::S3 => {
            let mut s = t1();
            let q = &mut s.objects[0].pose.orientation_wxyz;
            *q = quat_mul(yaw_quat(PI / 2.0), *q);
            Some(s)
        }
        Series::S5 | Series::T4 => Some(SceneFile {
            start: Some(pose(START_POSITION, down())),
            objects: vec![
                object_at(
                    "object",
                    "object",
                    OBJECT_RADIUS,
                    pose(CUBE_POSITION, yaw_quat(CUBE_YAW_DEG.to_radians())),
                ),
                object_at(
                    "destination",
                    "destination",
                    DESTINATION_RADIUS,
                    pose(PAD_POSITION, yaw_quat(PAD_YAW_DEG.to_radians())),
                ),
            ],
        }),
        Series::T3 => Some(SceneFile {
            start: Some(pose(START_POSITION, down())),
            objects: vec![
                object_at(
                    "pen",
                    "pen",
                    PEN_RADIUS,
                    pose(PEN_POSITION, yaw_quat(10f64.to_radians())),
                ),
                object_at(
                    "target",
                    "target",
                    SHEET_RADIUS,
                    pose(SHEET_POSITION, yaw_quat((-20f64).to_radians())),
                ),
            ],
        }),
        Series::T5 => Some(SceneFile {
            start: Some(pose(START_POSITION, down())),
            objects: vec![
                object_at(
                    "spoon",
                    "spoon",
                    SPOON_RADIUS,
                    pose(SPOON_POSITION, yaw_quat(0.0)),
                ),
                object_at(
                    "bowl",
                    "bowl",
                    BOWL_RADIUS,
                    pose(BOWL_POSITION, yaw_quat(0.0)),
                ),
            ],
        }),
        Series::S4 | Series::S6 | Series::S7 => None,
    }
}

/// Moves `p` on the table by up to `shift` in x and y and turns it by up to
/// `yaw` about up.
fn place_noise(rng: &mut SplitMix64, p: &mut PoseF64, shift: f64, yaw: f64) {
    p.position = (Vector3::from(p.position) + jitter3(rng, [shift, shift, 0.0])).into();
    p.orientation_wxyz = quat_mul(yaw_quat(yaw * rng.sym()), p.orientation_wxyz);
}

/// A random robot start: tool down, tilted up to 0.5 rad, any yaw.
fn random_start(rng: &mut SplitMix64) -> PoseF64 {
    let p = [
        0.25 + 0.25 * rng.unit(),
        0.30 * rng.sym(),
        0.30 + 0.25 * rng.unit(),
    ];
    let (tilt, dir) = (0.5 * rng.unit(), PI * rng.sym());
    pose(
        p,
        tilted_tool_quat(PI * rng.sym(), tilt * dir.cos(), tilt * dir.sin()),
    )
}

/// A random object pose: on a support up to 0.2 m high, tilted up to
/// `max_tilt`, any yaw.
fn random_object_pose(rng: &mut SplitMix64, max_tilt: f64) -> PoseF64 {
    let p = [
        0.38 + 0.32 * rng.unit(),
        0.35 * rng.sym(),
        0.03 + 0.17 * rng.unit(),
    ];
    let (tilt, dir) = (max_tilt * rng.unit(), PI * rng.sym());
    let yaw = yaw_quat(PI * rng.sym());
    pose(
        p,
        quat_mul(
            yaw,
            quat_exp(Vector3::new(tilt * dir.cos(), tilt * dir.sin(), 0.0)),
        ),
    )
}

/// Draws poses until `ok` holds (at most 200 tries; the last draw is kept).
fn draw_until<T>(
    rng: &mut SplitMix64,
    mut draw: impl FnMut(&mut SplitMix64) -> T,
    ok: impl Fn(&T) -> bool,
) -> T {
    let mut value = draw(rng);
    for _ in 0..200 {
        if ok(&value) {
            break;
        }
        value = draw(rng);
    }
    value
}

fn distance(a: impl Into<Vector3<f64>>, b: impl Into<Vector3<f64>>) -> f64 {
    (a.into() - b.into()).norm()
}

fn horizontal_distance(a: impl Into<Vector3<f64>>, b: impl Into<Vector3<f64>>) -> f64 {
    (a.into() - b.into()).xy().norm()
}

/// The scene of one demonstration.
fn layout(series: Series, rng: &mut SplitMix64) -> SceneFile {
    let start_noise = |rng: &mut SplitMix64, p: &mut PoseF64| {
        p.position = (Vector3::from(p.position) + jitter3(rng, [0.002; 3])).into();
        p.orientation_wxyz = quat_mul(p.orientation_wxyz, quat_exp(jitter3(rng, [0.01; 3])));
    };
    match series {
        Series::S1
        | Series::S2
        | Series::S3
        | Series::S5
        | Series::T3
        | Series::T4
        | Series::T5 => {
            let mut s = nominal_scene(series).unwrap_or(SceneFile {
                start: None,
                objects: Vec::new(),
            });
            let (shift, yaw) = match series {
                Series::T3 | Series::T4 | Series::T5 => (0.04, 25f64.to_radians()),
                _ => (0.003, 2f64.to_radians()),
            };
            if let Some(st) = s.start.as_mut() {
                start_noise(rng, st);
            }
            for o in &mut s.objects {
                place_noise(rng, &mut o.pose, shift, yaw);
            }
            s
        }
        Series::S4 => {
            let (start, target) = draw_until(
                rng,
                |r| (random_start(r), random_object_pose(r, 0.35)),
                |(s, t)| distance(s.position, t.position) > 0.30,
            );
            SceneFile {
                start: Some(start),
                objects: vec![object_at("target", "target", TARGET_RADIUS, target)],
            }
        }
        Series::S6 => {
            let mut s = nominal_scene(Series::S5).unwrap_or(SceneFile {
                start: None,
                objects: Vec::new(),
            });
            if let Some(st) = s.start.as_mut() {
                start_noise(rng, st);
            }
            let heights = [CUBE_POSITION[2], PAD_POSITION[2]];
            let on_table = |r: &mut SplitMix64, z: f64| {
                pose(
                    [0.35 + 0.30 * r.unit(), 0.35 * r.sym(), z],
                    yaw_quat(PI * r.sym()),
                )
            };
            let (a, b) = draw_until(
                rng,
                |r| (on_table(r, heights[0]), on_table(r, heights[1])),
                |(a, b)| horizontal_distance(a.position, b.position) > 0.25,
            );
            s.objects[0].pose = a;
            s.objects[1].pose = b;
            s
        }
        Series::S7 => {
            let mut s = nominal_scene(Series::S5).unwrap_or(SceneFile {
                start: None,
                objects: Vec::new(),
            });
            let (start, a, b) = draw_until(
                rng,
                |r| {
                    (
                        random_start(r),
                        random_object_pose(r, 0.35),
                        random_object_pose(r, 0.35),
                    )
                },
                |(s, a, b)| {
                    distance(a.position, b.position) > 0.25
                        && distance(s.position, a.position) > 0.30
                        && distance(s.position, b.position) > 0.30
                },
            );
            s.start = Some(start);
            s.objects[0].pose = a;
            s.objects[1].pose = b;
            s
        }
    }
}

// ---------------------------------------------------------------------------
// Motion.

/// Via-point jitter at contacts (grasp, place, pen tip, spoon), metres per axis.
const CONTACT_JITTER: f64 = 0.003;
/// Via-point jitter in free space, metres per axis.
const FREE_JITTER: f64 = 0.010;
/// Orientation jitter about each tool axis, radians.
const ORIENTATION_JITTER: f64 = 0.02;
/// Per-demonstration tempo variation (fraction).
const TEMPO: f64 = 0.12;
/// Per-leg duration variation (fraction).
const LEG_DURATION: f64 = 0.10;
/// Gripper opening on the pen and on the spoon's handle, metres.
const GRIPPER_ON_HANDLE: f64 = 0.012;

/// Appends legs from the current via point, drawing the variation.
struct Builder {
    rng: SplitMix64,
    tempo: f64,
    legs: Vec<Leg>,
    at: Via,
}

impl Builder {
    fn new(start: &PoseF64, mut rng: SplitMix64) -> Self {
        let tempo = 1.0 + TEMPO * rng.sym();
        Builder {
            rng,
            tempo,
            legs: Vec::new(),
            at: Via {
                p: start.position.into(),
                q: start.orientation_wxyz,
                g: GRIPPER_OPEN,
            },
        }
    }

    /// A via point near `p` (±`amp` per axis) with orientation `q` jittered.
    fn via(&mut self, p: Vector3<f64>, q: [f64; 4], amp: f64) -> Via {
        let dp = jitter3(&mut self.rng, [amp; 3]);
        let dq = jitter3(&mut self.rng, [ORIENTATION_JITTER; 3]);
        Via {
            p: p + dp,
            q: quat_mul(q, quat_exp(dq)),
            g: self.at.g,
        }
    }

    fn duration(&mut self, nominal: f64) -> f64 {
        nominal * self.tempo * (1.0 + LEG_DURATION * self.rng.sym())
    }

    fn leg(&mut self, to: Via, nominal: f64, bulge: Vector3<f64>, circle: Option<Circle>) {
        let dur = self.duration(nominal);
        self.legs.push(Leg {
            a: self.at,
            b: to,
            dur,
            bulge,
            circle,
        });
        self.at = to;
    }

    /// Straight minimum-jerk move.
    fn go(&mut self, to: Via, nominal: f64) {
        self.leg(to, nominal, Vector3::zeros(), None);
    }

    /// Free move, arcing up by about `up` and sideways by up to 2 cm; its
    /// duration follows the distance.
    fn arc(&mut self, to: Via, up: f64) {
        let d = to.p - self.at.p;
        let nominal = 0.9 + 2.6 * d.norm();
        let up = up * (1.0 + 0.3 * self.rng.sym());
        let side = 0.02 * self.rng.sym();
        self.leg(to, nominal, bulge(d, up, side), None);
    }

    fn hold(&mut self, nominal: f64) {
        self.go(self.at, nominal);
    }

    fn grip(&mut self, g: f64, nominal: f64) {
        let to = Via { g, ..self.at };
        self.go(to, nominal);
    }
}

/// `up` metres up plus `side` metres to the left of the horizontal direction `d`.
fn bulge(d: Vector3<f64>, up: f64, side: f64) -> Vector3<f64> {
    let left = Vector3::new(-d.y, d.x, 0.0);
    let n = left.norm();
    // `left * (1 / n)`, not `normalize` (`left / n`): the same seed keeps giving
    // the same files.
    let left = if n > 1e-9 {
        left * (1.0 / n)
    } else {
        Vector3::zeros()
    };
    left * side + Vector3::new(0.0, 0.0, up)
}

/// Of a parallel gripper's two grasps of `object` from above along its z axis
/// (tool z = -object z), the one nearer `current`.
fn grasp_orientation(object: [f64; 4], current: [f64; 4]) -> [f64; 4] {
    let a = quat_mul(object, tilted_tool_quat(0.0, 0.0, 0.0));
    let b = quat_mul(object, tilted_tool_quat(PI, 0.0, 0.0));
    if dot4(a, current).abs() >= dot4(b, current).abs() {
        a
    } else {
        b
    }
}

/// Point `local` in the frame of `p`.
fn at(p: &PoseF64, local: Vector3<f64>) -> Vector3<f64> {
    Vector3::from(p.position) + rotate(p.orientation_wxyz, local)
}

/// How an object is picked: tool centre height above its origin while gripping,
/// hover height above that, lift height, and the closed opening.
struct Pick {
    above: f64,
    hover: f64,
    lift: f64,
    closed: f64,
}

/// Settle, approach above the object, hesitate, descend, close, lift.
fn pick(b: &mut Builder, object: &PoseF64, how: &Pick) {
    let q = grasp_orientation(object.orientation_wxyz, b.at.q);
    b.hold(0.6);
    let pre = b.via(
        at(object, Vector3::new(0.0, 0.0, how.above + how.hover)),
        q,
        FREE_JITTER,
    );
    b.arc(pre, 0.03);
    b.hold(0.2);
    let grip = b.via(
        at(object, Vector3::new(0.0, 0.0, how.above)),
        q,
        CONTACT_JITTER,
    );
    b.go(grip, 1.0);
    b.grip(how.closed, 0.4);
    let lift = b.via(
        at(object, Vector3::new(0.0, 0.0, how.above + how.lift)),
        q,
        FREE_JITTER,
    );
    b.go(lift, 0.9);
}

/// Back to (near) the start, settle.
fn return_home(b: &mut Builder, start: &PoseF64) {
    let home = b.via(start.position.into(), start.orientation_wxyz, FREE_JITTER);
    b.arc(home, 0.03);
    b.hold(0.6);
}

/// T1: settle, reach straight for a point just above the target, descend,
/// close, lift a little, hold.
fn grasp(b: &mut Builder, target: &PoseF64) {
    let q = grasp_orientation(target.orientation_wxyz, b.at.q);
    b.hold(0.5);
    let near = b.via(
        at(target, Vector3::new(0.0, 0.0, GRASP_ABOVE_CUBE + 0.05)),
        q,
        FREE_JITTER,
    );
    b.arc(near, 0.02);
    let grip = b.via(
        at(target, Vector3::new(0.0, 0.0, GRASP_ABOVE_CUBE)),
        q,
        CONTACT_JITTER,
    );
    b.go(grip, 0.8);
    b.grip(GRIPPER_CLOSED, 0.4);
    let lift = b.via(
        at(target, Vector3::new(0.0, 0.0, GRASP_ABOVE_CUBE + 0.06)),
        q,
        FREE_JITTER,
    );
    b.go(lift, 0.8);
    b.hold(0.5);
}

/// T2 / T4: pick, transfer (arched, or with a horizontal loop), place, return.
fn pick_and_place(
    b: &mut Builder,
    start: &PoseF64,
    object: &PoseF64,
    destination: &PoseF64,
    curl: bool,
) {
    pick(
        b,
        object,
        &Pick {
            above: GRASP_ABOVE_CUBE,
            hover: HOVER_HEIGHT,
            lift: HOVER_HEIGHT,
            closed: GRIPPER_CLOSED,
        },
    );
    let q = grasp_orientation(destination.orientation_wxyz, b.at.q);
    let above = b.via(
        at(
            destination,
            Vector3::new(0.0, 0.0, PLACE_ABOVE_PAD + HOVER_HEIGHT),
        ),
        q,
        FREE_JITTER,
    );
    if curl {
        let d = above.p - b.at.p;
        let nominal = 1.5 + 2.6 * d.norm();
        let left = bulge(d, 0.0, 1.0);
        let forward = Vector3::new(left.y, -left.x, 0.0);
        let radius = 0.09 * (1.0 + 0.1 * b.rng.sym());
        let up = 0.03 * (1.0 + 0.3 * b.rng.sym());
        let circle = Circle {
            radius,
            turns: 1.0,
            phase0: -PI / 2.0,
            u: forward,
            v: left,
        };
        b.leg(above, nominal, Vector3::new(0.0, 0.0, up), Some(circle));
    } else {
        b.arc(above, 0.04);
    }
    b.hold(0.2);
    let put = b.via(
        at(destination, Vector3::new(0.0, 0.0, PLACE_ABOVE_PAD)),
        q,
        CONTACT_JITTER,
    );
    b.go(put, 1.1);
    b.grip(GRIPPER_OPEN, 0.4);
    let lift = b.via(
        at(
            destination,
            Vector3::new(0.0, 0.0, PLACE_ABOVE_PAD + HOVER_HEIGHT),
        ),
        q,
        FREE_JITTER,
    );
    b.go(lift, 0.9);
    return_home(b, start);
}

/// Tool centre above the pen's tip while holding it.
const PEN_GRIP: f64 = 0.11;

/// T3: pick the pen from its holder, transfer, draw an arrow on the sheet
/// (shaft along the sheet's x, two barbs), lift, return.
fn draw_arrow(b: &mut Builder, start: &PoseF64, pen: &PoseF64, sheet: &PoseF64) {
    pick(
        b,
        pen,
        &Pick {
            above: PEN_GRIP,
            hover: 0.10,
            lift: 0.15,
            closed: GRIPPER_ON_HANDLE,
        },
    );
    let q = b.at.q;
    let h = PEN_GRIP;
    let above = b.via(
        at(sheet, Vector3::new(-0.05, 0.0, h + 0.08)),
        q,
        FREE_JITTER,
    );
    b.arc(above, 0.04);
    b.hold(0.2);
    for (local, dur) in [
        ([-0.05, 0.0, h], 0.8),   // pen down at the tail
        ([0.05, 0.0, h], 1.2),    // shaft
        ([0.02, 0.025, h], 0.5),  // first barb
        ([0.05, 0.0, h], 0.5),    // back to the head
        ([0.02, -0.025, h], 0.5), // second barb
    ] {
        let p = b.via(at(sheet, Vector3::from(local)), q, CONTACT_JITTER);
        b.go(p, dur);
    }
    let up = b.via(
        at(sheet, Vector3::new(0.02, -0.025, h + 0.08)),
        q,
        FREE_JITTER,
    );
    b.go(up, 0.6);
    return_home(b, start);
}

/// Tool centre above the spoon's tip while holding it.
const SPOON_GRIP: f64 = 0.12;
/// Radius of the stirring circle, metres.
pub const STIR_RADIUS: f64 = 0.035;
/// Tool centre above the bowl's centre while stirring (the tip 2 cm above its
/// bottom).
const STIR_HEIGHT: f64 = 0.10;

/// T5: pick the spoon, transfer, stir three circles inside the bowl, raise,
/// put the spoon back into its holder, return.
fn stir(b: &mut Builder, start: &PoseF64, spoon: &PoseF64, bowl: &PoseF64) {
    let how = Pick {
        above: SPOON_GRIP,
        hover: 0.10,
        lift: 0.15,
        closed: GRIPPER_ON_HANDLE,
    };
    pick(b, spoon, &how);
    let q = b.at.q;
    let radius = STIR_RADIUS * (1.0 + 0.2 * b.rng.sym());
    let phase0 = PI * b.rng.sym();
    let (u, v) = (
        rotate(bowl.orientation_wxyz, Vector3::x()),
        rotate(bowl.orientation_wxyz, Vector3::y()),
    );
    // The circle's centre is within 1 cm of the bowl's axis; the entry is on it.
    let off = jitter3(&mut b.rng, [0.01, 0.01, CONTACT_JITTER]);
    let entry_local = off + Vector3::new(radius * phase0.cos(), radius * phase0.sin(), STIR_HEIGHT);
    let above = b.via(
        at(bowl, entry_local + Vector3::new(0.0, 0.0, 0.15)),
        q,
        FREE_JITTER,
    );
    b.arc(above, 0.04);
    let entry = b.via(at(bowl, entry_local), q, 0.0);
    b.go(entry, 1.0);
    let stirred = b.via(entry.p, q, 0.002);
    let circle = Circle {
        radius,
        turns: 3.0,
        phase0,
        u,
        v,
    };
    b.leg(stirred, 4.5, Vector3::zeros(), Some(circle));
    let raised = b.via(stirred.p + v_up(bowl) * 0.15, q, FREE_JITTER);
    b.go(raised, 0.9);
    let back = b.via(
        at(spoon, Vector3::new(0.0, 0.0, how.above + how.lift)),
        grasp_orientation(spoon.orientation_wxyz, q),
        FREE_JITTER,
    );
    b.arc(back, 0.04);
    let put = b.via(
        at(spoon, Vector3::new(0.0, 0.0, how.above)),
        back.q,
        CONTACT_JITTER,
    );
    b.go(put, 1.0);
    b.grip(GRIPPER_OPEN, 0.4);
    let lift = b.via(
        at(spoon, Vector3::new(0.0, 0.0, how.above + how.hover)),
        back.q,
        FREE_JITTER,
    );
    b.go(lift, 0.8);
    return_home(b, start);
}

/// The object's z axis in the world.
fn v_up(p: &PoseF64) -> Vector3<f64> {
    rotate(p.orientation_wxyz, Vector3::z())
}

// ---------------------------------------------------------------------------
// Command.

pub(crate) fn file_stem(series: Series, index: usize) -> String {
    format!("{}_d{:02}", series.tag(), index + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synth_command(list: &str, out: &std::path::Path, seed: u64) -> crate::error::CliResult<()> {
        crate::cmd::synth::run(&crate::cmd::synth::Args {
            series: list.into(),
            output: out.into(),
            seed,
        })
    }

    fn yaw_of(q: [f64; 4]) -> f64 {
        // Heading of the object's x axis in the horizontal plane.
        let x = rotate(q, Vector3::x());
        x[1].atan2(x[0])
    }

    fn wrap(a: f64) -> f64 {
        (a + PI).rem_euclid(2.0 * PI) - PI
    }

    fn bits(g: &Generated) -> (String, String) {
        (
            crate::format::demo_csv::format_demo(&g.demo),
            crate::format::scene::format_scene(&g.scene),
        )
    }

    #[test]
    fn parses_lists_and_ranges() {
        use Series::*;
        assert_eq!(
            parse_series_list("S1..S7").unwrap(),
            vec![S1, S2, S3, S4, S5, S6, S7]
        );
        assert_eq!(parse_series_list("T3..T5").unwrap(), vec![T3, T4, T5]);
        assert_eq!(parse_series_list("S1,S3,T4").unwrap(), vec![S1, S3, T4]);
        assert_eq!(
            parse_series_list(" s2..S3 , T5,S2").unwrap(),
            vec![S2, S3, T5]
        );
        assert_eq!(parse_series_list("S4..S4").unwrap(), vec![S4]);
        for (bad, names) in [
            ("S8", "`S8`"),
            ("S1..S9", "`S9`"),
            ("S1,,S2", "empty"),
            ("T1", "`T1`"),
            ("S7..S1", "`S7..S1`"),
            ("S5..T4", "`S5..T4`"),
            ("", "empty"),
        ] {
            let e = parse_series_list(bad).unwrap_err();
            assert!(e.contains(names), "{bad}: {e}");
            assert!(!e.contains('\n'), "{bad}: {e}");
            if bad != "S7..S1" {
                assert!(e.contains("S1..S7") && e.contains("T3..T5"), "{bad}: {e}");
            }
        }
    }

    #[test]
    fn deterministic_for_a_seed_and_seeds_differ() {
        for s in Series::ALL {
            let a = generate(s, 7, 3);
            assert_eq!(bits(&a), bits(&generate(s, 7, 3)), "{s:?}");
            assert_ne!(bits(&a).0, bits(&generate(s, 8, 3)).0, "{s:?}");
            assert_ne!(bits(&a).0, bits(&generate(s, 7, 4)).0, "{s:?}");
        }
    }

    #[test]
    fn command_writes_the_layout_deterministically() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        synth_command("S1,S5,T3", &a, 5).unwrap();
        synth_command("S1,S5,T3", &b, 5).unwrap();
        for (task, tag) in [("T1", "S1"), ("T2", "S5"), ("T3", "T3")] {
            let mut names: Vec<String> = std::fs::read_dir(a.join(task))
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            names.sort();
            assert_eq!(names.len(), 2 * DEMOS_PER_SERIES, "{task}");
            assert_eq!(names[0], format!("{tag}_d01.csv"));
            assert_eq!(names[1], format!("{tag}_d01.scene.json"));
            for n in &names {
                let x = std::fs::read(a.join(task).join(n)).unwrap();
                let y = std::fs::read(b.join(task).join(n)).unwrap();
                assert_eq!(x, y, "{task}/{n}");
            }
        }
        // What was written reads back through the product's own readers.
        let csv = a.join("T1/S1_d01.csv");
        let demo = crate::format::demo_csv::read_demo(&csv).unwrap();
        assert_eq!(demo, generate(Series::S1, 5, 0).demo);
        crate::format::scene::read_scene(&a.join("T1/S1_d01.scene.json")).unwrap();
        let e = synth_command("S1..S9", &a, 5).unwrap_err().0;
        assert!(
            e.contains("`S9`") && e.contains("fix:") && !e.contains('\n'),
            "{e}"
        );
    }

    #[test]
    fn scene_start_is_the_first_sample_and_demos_are_plausible() {
        for s in Series::ALL {
            for i in [0, 19] {
                let g = generate(s, 1, i);
                let first = &g.demo.rows[0];
                let start = g.scene.start.as_ref().unwrap();
                assert_eq!(start.position, first.position);
                assert_eq!(start.orientation_wxyz, first.orientation_wxyz);
                let t = g.demo.rows.last().unwrap().t;
                assert!((3.0..30.0).contains(&t), "{s:?}: {t} s");
                let mut peak = 0.0f64;
                for w in g.demo.rows.windows(2) {
                    peak = peak.max(distance(w[1].position, w[0].position) * RATE_HZ);
                }
                assert!((0.1..1.2).contains(&peak), "{s:?} {i}: peak {peak} m/s");
                let kinds: Vec<&str> = g.scene.objects.iter().map(|o| o.kind.as_str()).collect();
                let want: &[&str] = match s.task() {
                    "T1" => &["target"],
                    "T2" | "T4" => &["object", "destination"],
                    "T3" => &["pen", "target"],
                    _ => &["spoon", "bowl"],
                };
                assert_eq!(kinds, want, "{s:?}");
                // Every object is reachable above the table.
                for o in &g.scene.objects {
                    assert!(o.pose.position[2] >= 0.0 && o.pose.position[2] < 0.25);
                }
            }
        }
    }

    #[test]
    fn s2_is_s1_with_the_whole_scenario_rotated_90_deg_about_up() {
        let (a, b) = (
            nominal_scene(Series::S1).unwrap(),
            nominal_scene(Series::S2).unwrap(),
        );
        let rel = |s: &SceneFile| {
            let st = s.start.as_ref().unwrap();
            let t = &s.objects[0].pose;
            (
                Vector3::from(t.position) - Vector3::from(st.position),
                yaw_of(t.orientation_wxyz),
                yaw_of(st.orientation_wxyz),
            )
        };
        let (ra, ta, sa) = rel(&a);
        let (rb, tb, sb) = rel(&b);
        let turned = rotate(yaw_quat(PI / 2.0), ra);
        assert!(distance(turned, rb) < 1e-12);
        assert!(wrap(tb - ta - PI / 2.0).abs() < 1e-9);
        assert!(wrap(sb - sa - PI / 2.0).abs() < 1e-9);
        // The generated demonstrations keep the geometry within the placement noise.
        for i in 0..DEMOS_PER_SERIES {
            let (ga, gb) = (generate(Series::S1, 3, i), generate(Series::S2, 3, i));
            let (ra, ta, _) = rel(&ga.scene);
            let (rb, tb, _) = rel(&gb.scene);
            assert!(distance(rotate(yaw_quat(PI / 2.0), ra), rb) < 0.015, "{i}");
            assert!(wrap(tb - ta - PI / 2.0).abs() < 0.08, "{i}");
            // The demonstrated motion is turned with it: its horizontal travel
            // direction at the grasp is rotated by about 90 deg.
            let heading = |g: &Generated| {
                let d = Vector3::from(g.demo.rows.last().unwrap().position)
                    - Vector3::from(g.demo.rows[0].position);
                d.y.atan2(d.x)
            };
            assert!(
                wrap(heading(&gb) - heading(&ga) - PI / 2.0).abs() < 0.1,
                "{i}"
            );
        }
    }

    #[test]
    fn s3_differs_from_s1_only_by_the_target_yaw() {
        let (a, b) = (
            nominal_scene(Series::S1).unwrap(),
            nominal_scene(Series::S3).unwrap(),
        );
        assert_eq!(a.start, b.start);
        let (ta, tb) = (&a.objects[0].pose, &b.objects[0].pose);
        assert_eq!(ta.position, tb.position);
        assert!(
            wrap(yaw_of(tb.orientation_wxyz) - yaw_of(ta.orientation_wxyz) - PI / 2.0).abs() < 1e-9
        );
        let up = |q: [f64; 4]| rotate(q, Vector3::z());
        assert!(distance(up(ta.orientation_wxyz), up(tb.orientation_wxyz)) < 1e-12);
        for i in 0..DEMOS_PER_SERIES {
            let (ga, gb) = (generate(Series::S1, 3, i), generate(Series::S3, 3, i));
            let (pa, pb) = (&ga.scene.objects[0].pose, &gb.scene.objects[0].pose);
            assert!(distance(pa.position, pb.position) < 0.01);
            let d = wrap(yaw_of(pb.orientation_wxyz) - yaw_of(pa.orientation_wxyz));
            assert!((d - PI / 2.0).abs() < 0.08, "{i}: {d}");
            let (sa, sb) = (ga.scene.start.unwrap(), gb.scene.start.unwrap());
            assert!(distance(sa.position, sb.position) < 0.008);
        }
    }

    #[test]
    fn s4_s6_s7_draw_new_scenes_per_demonstration() {
        for s in [Series::S4, Series::S6, Series::S7] {
            let a = generate(s, 2, 0).scene;
            let b = generate(s, 2, 1).scene;
            let moved = distance(a.objects[0].pose.position, b.objects[0].pose.position);
            assert!(moved > 0.01, "{s:?}: {moved}");
        }
        // S6 stays on the table, turned about up only; S7 tilts.
        let g = generate(Series::S6, 2, 4).scene;
        for o in &g.objects {
            let q = o.pose.orientation_wxyz;
            assert!(q[1].abs() < 1e-12 && q[2].abs() < 1e-12);
        }
        let tilted = (0..DEMOS_PER_SERIES).any(|i| {
            let q = generate(Series::S7, 2, i).scene.objects[0]
                .pose
                .orientation_wxyz;
            q[1].abs() > 0.05 || q[2].abs() > 0.05
        });
        assert!(tilted);
    }

    #[test]
    fn pick_and_place_returns_to_the_start() {
        for s in [Series::S5, Series::S6, Series::S7, Series::T4] {
            for i in 0..DEMOS_PER_SERIES {
                let g = generate(s, 1, i);
                let (first, last) = (&g.demo.rows[0], g.demo.rows.last().unwrap());
                let away = g
                    .demo
                    .rows
                    .iter()
                    .map(|r| distance(r.position, first.position))
                    .fold(0.0, f64::max);
                assert!(away > 0.25, "{s:?} {i}: {away}");
                let back = distance(last.position, first.position);
                assert!(back < 0.02, "{s:?} {i}: ends {back} m from the start");
            }
        }
    }

    #[test]
    fn gripper_closes_near_the_grasped_object_and_opens_at_the_destination() {
        for s in Series::ALL {
            for i in [0, 7] {
                let g = generate(s, 4, i);
                let o = &g.scene.objects[0].pose;
                let grip_point = match s {
                    Series::T3 => at(o, Vector3::new(0.0, 0.0, PEN_GRIP)),
                    Series::T5 => at(o, Vector3::new(0.0, 0.0, SPOON_GRIP)),
                    _ => at(o, Vector3::new(0.0, 0.0, GRASP_ABOVE_CUBE)),
                };
                let (mut closing, mut opening) = (0, 0);
                for w in g.demo.rows.windows(2) {
                    let dg = w[1].gripper.unwrap() - w[0].gripper.unwrap();
                    if dg < 0.0 {
                        closing += 1;
                        let d = distance(w[0].position, grip_point);
                        assert!(d < 0.012, "{s:?} {i}: closing {d} m from the grasp");
                    } else if dg > 0.0 {
                        opening += 1;
                        let put = match s {
                            Series::T5 => grip_point,
                            _ => at(
                                &g.scene.objects[1].pose,
                                Vector3::new(0.0, 0.0, PLACE_ABOVE_PAD),
                            ),
                        };
                        let d = distance(w[0].position, put);
                        assert!(d < 0.012, "{s:?} {i}: opening {d} m from the place");
                    }
                }
                assert!(closing > 10, "{s:?}");
                let opens = !matches!(
                    s,
                    Series::S1 | Series::S2 | Series::S3 | Series::S4 | Series::T3
                );
                assert_eq!(opening > 0, opens, "{s:?}");
            }
        }
    }

    #[test]
    fn t5_stirs_in_circles_inside_the_bowl() {
        for i in 0..DEMOS_PER_SERIES {
            let g = generate(Series::T5, 1, i);
            let bowl = &g.scene.objects[1];
            assert_eq!(bowl.kind, "bowl");
            let centre = bowl.pose.position;
            // Samples with the spoon down in the bowl (tool centre below the rim + grip).
            let inside: Vec<[f64; 3]> = g
                .demo
                .rows
                .iter()
                .map(|r| r.position)
                .filter(|p| {
                    p[2] < centre[2] + STIR_HEIGHT + 0.01
                        && horizontal_distance(*p, centre) < bowl.radius
                })
                .collect();
            assert!(inside.len() > 300, "{i}: {}", inside.len());
            let mut turned = 0.0;
            let mut prev: Option<f64> = None;
            for p in &inside {
                let r = horizontal_distance(*p, centre);
                assert!(r < 0.8 * bowl.radius, "{i}: r = {r}");
                let a = (p[1] - centre[1]).atan2(p[0] - centre[0]);
                if let Some(b) = prev {
                    turned += wrap(a - b);
                }
                prev = Some(a);
            }
            let turns = turned.abs() / (2.0 * PI);
            assert!((2.8..3.2).contains(&turns), "{i}: {turns} turns");
        }
    }

    #[test]
    fn t4_curls_and_t3_draws_on_the_sheet() {
        // T4: the transfer loops: while carrying, the direction of travel (top
        // view) turns by about a full turn; S5's arched transfer turns little.
        let winding = |g: &Generated| {
            let mut total = 0.0;
            let mut prev: Option<f64> = None;
            for w in g.demo.rows.windows(2) {
                let d = Vector3::from(w[1].position) - Vector3::from(w[0].position);
                if w[0].gripper != Some(GRIPPER_CLOSED) || d[0].hypot(d[1]) < 0.0005 {
                    continue;
                }
                let a = d[1].atan2(d[0]);
                if let Some(b) = prev {
                    total += wrap(a - b);
                }
                prev = Some(a);
            }
            total.abs()
        };
        for i in 0..DEMOS_PER_SERIES {
            let t4 = winding(&generate(Series::T4, 1, i));
            assert!((1.6 * PI..2.4 * PI).contains(&t4), "{i}: T4 turns {t4}");
            let s5 = winding(&generate(Series::S5, 1, i));
            assert!(s5 < 0.5 * PI, "{i}: S5 turns {s5}");
        }
        // T3: the pen tip (tool centre PEN_GRIP above it) travels on the sheet.
        let g = generate(Series::T3, 1, 0);
        let sheet = &g.scene.objects[1].pose;
        let on_sheet = g
            .demo
            .rows
            .iter()
            .filter(|r| {
                let tip = Vector3::from(r.position) - Vector3::new(0.0, 0.0, PEN_GRIP);
                (tip[2] - sheet.position[2]).abs() < 0.006
                    && horizontal_distance(tip, sheet.position) < 0.07
            })
            .count();
        assert!(on_sheet > 200, "{on_sheet}");
    }

    /// The segmentation visits the objects in the task's order (f_0 = start):
    /// transfers go from object to object, not through the start's hull.
    #[test]
    fn every_series_learns() {
        use teachonce_core::SegmentKind;
        for s in Series::ALL {
            let want: &[u8] = match s.task() {
                "T1" => &[0, 1],
                "T5" => &[0, 1, 2, 1, 0],
                _ => &[0, 1, 2, 0],
            };
            for i in (0..DEMOS_PER_SERIES).step_by(3) {
                let g = generate(s, 1, i);
                let learned = crate::pipeline::learn_parsed(
                    &g.demo,
                    std::path::Path::new("gen.csv"),
                    &g.scene,
                    std::path::Path::new("gen.scene.json"),
                    &crate::pipeline::LearnOptions::default(),
                )
                .unwrap();
                let p = &learned.program;
                assert_eq!(p.frames().len(), 1 + g.scene.objects.len());
                let mut visited: Vec<u8> = Vec::new();
                for seg in p.segments() {
                    if let SegmentKind::Object { frame } = seg.kind {
                        if visited.last() != Some(&frame) {
                            visited.push(frame);
                        }
                    }
                }
                assert_eq!(visited, want, "{s:?} demonstration {i}");
            }
        }
    }
}
