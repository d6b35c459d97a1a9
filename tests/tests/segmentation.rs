//! Learning: the segmentation U, the weights W and the segments (paper III-A), the
//! threshold rules (IV-A, method.md) and the learning errors.
// Index loops over sample ranges read closer to the paper's notation.
#![allow(clippy::needless_range_loop)]

use teachonce_core::{
    learn, learn_with, DemoSample, Distance, Error, Euclidean, Frame, LearnConfig, PoseFault,
    Program, SceneObject, Segment, SegmentKind, NO_FRAME,
};
use teachonce_tests::{boxed, object, sample, Prog, Q_DOWN, Q_IDENTITY};

fn obj(kind: SegmentKind, first: u32, last: u32) -> (SegmentKind, u32, u32) {
    (kind, first, last)
}

fn kinds(program: &Prog) -> Vec<(SegmentKind, u32, u32)> {
    program
        .segments()
        .iter()
        .map(|s: &Segment| (s.kind, s.first, s.last))
        .collect()
}

const fn on(frame: u8) -> SegmentKind {
    SegmentKind::Object { frame }
}

const fn transfer(from: u8, to: u8) -> SegmentKind {
    SegmentKind::Transfer { from, to }
}

/// Samples along straight lines through `points`, `per_leg` samples per leg (the
/// first point included once), 10 ms apart.
fn polyline(points: &[[f32; 3]], per_leg: usize) -> Vec<DemoSample> {
    let mut out = vec![sample(0.0, points[0], Q_DOWN, 0.0)];
    for pair in points.windows(2) {
        for i in 1..=per_leg {
            let s = i as f32 / per_leg as f32;
            let p = [
                pair[0][0] + (pair[1][0] - pair[0][0]) * s,
                pair[0][1] + (pair[1][1] - pair[0][1]) * s,
                pair[0][2] + (pair[1][2] - pair[0][2]) * s,
            ];
            let t = out.len() as f32 * 0.01;
            out.push(sample(t, p, Q_DOWN, 0.0));
        }
    }
    out
}

fn learn_default(demo: &[DemoSample], objects: &[SceneObject]) -> Box<Prog> {
    let mut program = boxed::<512, 8, 64>();
    learn(demo, objects, &LearnConfig::default(), &mut program).expect("learns");
    program
}

/// The paper's example of W (Sec. III-A): `t_0` on `f_0`, `t_3` on `f_2`, `t_1` and
/// `t_2` on no frame: columns 1 and 2 get 0.5 for `f_0` and 0.5 for `f_2`, i.e. a
/// transfer `f_0 -> f_2`; `f_1` is never referenced.
#[test]
fn paper_worked_example_of_w() {
    let demo = [
        sample(0.0, [0.0, 0.0, 0.5], Q_DOWN, 0.0),
        sample(0.1, [0.2, 0.0, 0.5], Q_DOWN, 0.0),
        sample(0.2, [0.4, 0.0, 0.5], Q_DOWN, 0.0),
        sample(0.3, [0.6, 0.0, 0.5], Q_DOWN, 0.0),
    ];
    let objects = [
        object("far", "cup", [1.0, 1.0, 0.0], Q_IDENTITY, 0.01),
        object("goal", "pad", [0.6, 0.0, 0.5], Q_IDENTITY, 0.01),
    ];
    let program = learn_default(&demo, &objects);
    // d_max = min(2 s_max, o_min) = min(2 * 0.02, 0.6 / 2) = 0.04 for every frame.
    for f in program.frames() {
        assert!((f.d_max - 0.04).abs() < 1e-7, "{f:?}");
    }
    assert_eq!(
        kinds(&program),
        vec![
            obj(on(0), 0, 0),
            obj(transfer(0, 2), 1, 2),
            obj(on(2), 3, 3)
        ]
    );
    let segment_of: Vec<u16> = program.samples().iter().map(|s| s.segment).collect();
    assert_eq!(segment_of, vec![0, 1, 1, 2]);
    assert_eq!(program.frames()[0].name.as_str(), "start");
    assert_eq!(program.frames()[2].name.as_str(), "goal");
    assert_eq!(program.frames()[0].pose, demo[0].pose);
    // The transfer samples are 0.2 m from f_0 / f_2: outside every blend band (0.04).
    assert!(program.samples().iter().all(|s| s.blend_frame == NO_FRAME));
}

/// Fig. 1: start `f_0`, objects `O1`, `O2`: `f_0`, transfer, `O1`, transfer, `O2`.
#[test]
fn figure_1_start_two_objects() {
    let start = [0.0, 0.0, 0.5];
    let o1 = [0.5, 0.0, 0.0];
    let o2 = [0.5, 0.5, 0.0];
    let objects = [
        object("o1", "cup", o1, Q_IDENTITY, 0.03),
        object("o2", "pad", o2, Q_IDENTITY, 0.03),
    ];
    let demo = polyline(
        &[
            start,
            [0.25, 0.0, 0.4],
            [0.5, 0.0, 0.02],
            [0.5, 0.0, 0.01],
            [0.5, 0.25, 0.3],
            [0.5, 0.5, 0.02],
        ],
        20,
    );
    let program = learn_default(&demo, &objects);
    let got: Vec<SegmentKind> = program.segments().iter().map(|s| s.kind).collect();
    assert_eq!(
        got,
        vec![on(0), transfer(0, 1), on(1), transfer(1, 2), on(2)]
    );
    let segs = program.segments();
    assert_eq!(segs[0].first, 0);
    assert_eq!(segs[4].last as usize, demo.len() - 1);
    // d_max = min(2 * 0.06, o_min) with o_min = 0.25 (O1-O2): 0.12.
    assert!((program.frames()[1].d_max - 0.12).abs() < 1e-6);
    // Every sample of an object segment is within d_max of that object, or between
    // two samples of it.
    for s in segs {
        if let SegmentKind::Object { frame } = s.kind {
            let f = &program.frames()[frame as usize];
            let d = Euclidean.distance(f, &demo[s.first as usize]);
            assert!(d < f.d_max);
        }
    }
}

/// Leaving an object and coming back keeps the excursion with the object.
#[test]
fn leave_and_return_is_one_object_segment() {
    let start = [0.0, 0.0, 0.5];
    let o1 = [0.5, 0.0, 0.0];
    let o2 = [0.5, 0.5, 0.0];
    let objects = [
        object("o1", "cup", o1, Q_IDENTITY, 0.03),
        object("o2", "pad", o2, Q_IDENTITY, 0.03),
    ];
    let demo = polyline(
        &[
            start,
            [0.5, 0.0, 0.02],
            [0.5, 0.0, 0.3],  // up and out of O1's hull (0.12) ...
            [0.5, 0.0, 0.02], // ... and back
            [0.5, 0.5, 0.02],
        ],
        20,
    );
    let program = learn_default(&demo, &objects);
    let got: Vec<SegmentKind> = program.segments().iter().map(|s| s.kind).collect();
    assert_eq!(
        got,
        vec![on(0), transfer(0, 1), on(1), transfer(1, 2), on(2)]
    );
    let seg = program.segments()[2];
    // The top of the excursion (sample 40, 0.3 m above O1) is in O1's segment.
    let d_max = program.frames()[1].d_max;
    assert!(Euclidean.distance(&program.frames()[1], &demo[40]) > 2.0 * d_max);
    assert!(seg.first < 40 && 40 < seg.last);
    assert_eq!(program.samples()[40].segment, 2);
}

/// Tail rule: nothing after, the last referenced frame keeps the samples.
#[test]
fn tail_goes_to_last_referenced_frame() {
    let objects = [
        object("o1", "cup", [0.5, 0.0, 0.0], Q_IDENTITY, 0.03),
        object("o2", "pad", [0.5, 0.5, 0.0], Q_IDENTITY, 0.03),
    ];
    let demo = polyline(
        &[
            [0.0, 0.0, 0.5],
            [0.5, 0.0, 0.02],
            [0.5, 0.5, 0.02],
            [0.9, 0.9, 0.6], // away from everything, and the end
        ],
        20,
    );
    let program = learn_default(&demo, &objects);
    let got = kinds(&program);
    assert_eq!(got.len(), 5);
    assert_eq!(got[4].0, on(2));
    assert_eq!(got[4].2 as usize, demo.len() - 1);
    let last = demo.last().unwrap();
    assert!(Euclidean.distance(&program.frames()[2], last) > program.frames()[2].d_max);
}

/// A distance under which `f_0` is never near (so `t_0` is not on `f_0`).
struct NoStart;

impl Distance for NoStart {
    fn distance(&self, frame: &Frame, sample: &DemoSample) -> f32 {
        if frame.kind.as_str() == "start" {
            1e3
        } else {
            Euclidean.distance(frame, sample)
        }
    }
}

/// Head rule: nothing before, the first referenced frame takes the samples.
#[test]
fn head_goes_to_first_referenced_frame() {
    let objects = [
        object("o1", "cup", [0.5, 0.0, 0.0], Q_IDENTITY, 0.03),
        object("o2", "pad", [0.5, 0.5, 0.0], Q_IDENTITY, 0.03),
    ];
    let demo = polyline(&[[0.0, 0.0, 0.5], [0.5, 0.0, 0.02], [0.5, 0.5, 0.02]], 20);
    let mut program = boxed::<512, 8, 64>();
    learn_with(
        &demo,
        &objects,
        &LearnConfig::default(),
        &NoStart,
        &mut program,
    )
    .unwrap();
    let got = kinds(&program);
    assert_eq!(got[0].0, on(1), "{got:?}");
    assert_eq!(got[0].1, 0);
    let kinds_only: Vec<SegmentKind> = got.iter().map(|g| g.0).collect();
    assert_eq!(kinds_only, vec![on(1), transfer(1, 2), on(2)]);
}

/// Nothing referenced at all: everything stays with `f_0`.
#[test]
fn nothing_referenced_stays_with_start() {
    let objects = [object("o1", "cup", [0.5, 0.0, 0.0], Q_IDENTITY, 0.03)];
    let demo = polyline(&[[0.0, 0.0, 0.5], [0.0, 0.4, 0.5]], 20);
    let mut program = boxed::<512, 8, 64>();
    learn_with(
        &demo,
        &objects,
        &LearnConfig::default(),
        &NoStart,
        &mut program,
    )
    .unwrap();
    assert_eq!(kinds(&program), vec![obj(on(0), 0, 20)]);
    // No objects at all: one f_0 segment too.
    let program = learn_default(&demo, &[]);
    assert_eq!(kinds(&program), vec![obj(on(0), 0, 20)]);
}

/// A distance with ties: frames 1 and 2 are equally near, `f_0` farther.
struct Tied;

impl Distance for Tied {
    fn distance(&self, frame: &Frame, _: &DemoSample) -> f32 {
        if frame.kind.as_str() == "start" {
            0.01
        } else {
            0.0
        }
    }
}

/// All equal.
struct AllEqual;

impl Distance for AllEqual {
    fn distance(&self, _: &Frame, _: &DemoSample) -> f32 {
        0.001
    }
}

/// Ties go to the lowest frame index (the paper picks at random).
#[test]
fn ties_go_to_lowest_frame_index() {
    let objects = [
        object("o1", "cup", [0.5, 0.0, 0.0], Q_IDENTITY, 0.03),
        object("o2", "pad", [0.5, 0.5, 0.0], Q_IDENTITY, 0.03),
        object("o3", "box", [0.0, 0.5, 0.0], Q_IDENTITY, 0.03),
    ];
    let demo = polyline(&[[0.0, 0.0, 0.5], [0.5, 0.5, 0.0]], 10);
    let mut program = boxed::<512, 8, 64>();
    learn_with(
        &demo,
        &objects,
        &LearnConfig::default(),
        &Tied,
        &mut program,
    )
    .unwrap();
    assert_eq!(kinds(&program), vec![obj(on(1), 0, 10)]);
    learn_with(
        &demo,
        &objects,
        &LearnConfig::default(),
        &AllEqual,
        &mut program,
    )
    .unwrap();
    assert_eq!(kinds(&program), vec![obj(on(0), 0, 10)]);
}

fn frame_thresholds(program: &Prog) -> Vec<(f32, f32)> {
    program
        .frames()
        .iter()
        .map(|f| (f.d_max, f.d_blend))
        .collect()
}

fn assert_thresholds(got: &[(f32, f32)], want: &[(f32, f32)]) {
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g.0 - w.0).abs() < 1e-6 && (g.1 - w.1).abs() < 1e-6,
            "frame {i}: got {g:?}, want {w:?}"
        );
    }
}

/// `d_max = min(2 s_max, o_min)`, `s_max` the largest diameter, `o_min` half the
/// smallest distance between frames (f_0 included), `d_blend = min(1.5 d_max, o_min)`;
/// call-level overrides, then per-object ones take precedence.
#[test]
fn threshold_rules_and_overrides() {
    let demo = polyline(&[[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]], 5);
    let a = [1.0, 0.0, 0.0];
    // o_min wins: A-B 0.3 apart gives o_min = 0.15 < 2 s_max = 0.2.
    let objects = [
        object("a", "cup", a, Q_IDENTITY, 0.05),
        object("b", "cup", [1.3, 0.0, 0.0], Q_IDENTITY, 0.02),
    ];
    let program = learn_default(&demo, &objects);
    assert_thresholds(&frame_thresholds(&program), &[(0.15, 0.15); 3]);

    // 2 s_max wins: s_max is the largest *diameter* 0.04, so d_max = 0.08 (a radius
    // rule would give 0.04); d_blend = min(0.12, 0.15) = 0.12.
    let objects = [
        object("a", "cup", a, Q_IDENTITY, 0.02),
        object("b", "cup", [1.3, 0.0, 0.0], Q_IDENTITY, 0.01),
    ];
    let program = learn_default(&demo, &objects);
    assert_thresholds(&frame_thresholds(&program), &[(0.08, 0.12); 3]);

    // o_min counts f_0: the start 0.1 above A gives o_min = 0.05.
    let near_start = polyline(&[[1.0, 0.0, 0.1], [1.0, 0.0, 0.5]], 5);
    let program = learn_default(&near_start, &objects);
    assert_thresholds(&frame_thresholds(&program), &[(0.05, 0.05); 3]);

    // A call-level d_max applies to every frame; d_blend then follows the rule with
    // it (min(1.5 * 0.07, o_min = 0.15)).
    let config = LearnConfig {
        d_max: Some(0.07),
        ..Default::default()
    };
    let mut program = boxed::<512, 8, 64>();
    learn(&demo, &objects, &config, &mut program).unwrap();
    assert_thresholds(&frame_thresholds(&program), &[(0.07, 0.105); 3]);

    // Per-object overrides beat the call's; the call's d_blend beats the rule.
    let mut objects_o = objects.clone();
    objects_o[0].d_blend = Some(0.09);
    objects_o[1].d_max = Some(0.03);
    let config = LearnConfig {
        d_max: Some(0.07),
        d_blend: Some(0.1),
        ..Default::default()
    };
    learn(&demo, &objects_o, &config, &mut program).unwrap();
    assert_thresholds(
        &frame_thresholds(&program),
        &[(0.07, 0.1), (0.07, 0.09), (0.03, 0.1)],
    );
    // Per-object d_max with the rule's d_blend: min(1.5 * 0.03, o_min).
    let mut objects_p = objects.clone();
    objects_p[1].d_max = Some(0.03);
    let program = learn_default(&demo, &objects_p);
    assert_thresholds(
        &frame_thresholds(&program),
        &[(0.08, 0.12), (0.08, 0.12), (0.03, 0.045)],
    );
}

fn good_demo() -> Vec<DemoSample> {
    polyline(&[[0.0, 0.0, 0.5], [0.5, 0.0, 0.02], [0.5, 0.5, 0.02]], 10)
}

fn good_objects() -> Vec<SceneObject> {
    vec![
        object("o1", "cup", [0.5, 0.0, 0.0], Q_IDENTITY, 0.03),
        object("o2", "pad", [0.5, 0.5, 0.0], Q_IDENTITY, 0.03),
    ]
}

fn learn_err(demo: &[DemoSample], objects: &[SceneObject]) -> Error {
    let mut program = boxed::<512, 8, 64>();
    let err = learn(demo, objects, &LearnConfig::default(), &mut program).unwrap_err();
    // On error the program is left empty.
    assert!(program.samples().is_empty() && program.segments().is_empty());
    assert!(program.frames().is_empty());
    err
}

/// Every learning error names its culprit.
#[test]
fn learning_errors_carry_culprits() {
    let objects = good_objects();
    assert_eq!(learn_err(&[], &objects), Error::EmptyDemonstration);

    // Capacity: samples, frames, segments.
    let demo = good_demo();
    let mut tiny = Box::new(Program::<4, 8, 8>::new());
    assert_eq!(
        learn(&demo, &objects, &LearnConfig::default(), &mut tiny),
        Err(Error::TooManySamples { capacity: 4 })
    );
    let mut two_frames = Box::new(Program::<64, 2, 8>::new());
    assert_eq!(
        learn(&demo, &objects, &LearnConfig::default(), &mut two_frames),
        Err(Error::TooManyFrames { capacity: 2 })
    );
    let mut two_segments = Box::new(Program::<64, 4, 2>::new());
    assert_eq!(
        learn(&demo, &objects, &LearnConfig::default(), &mut two_segments),
        Err(Error::TooManySegments { capacity: 2 })
    );

    // Times.
    let mut bad = demo.clone();
    bad[3].t = f32::NAN;
    assert_eq!(learn_err(&bad, &objects), Error::BadTime { sample: 3 });
    let mut bad = demo.clone();
    bad[0].t = f32::INFINITY;
    assert_eq!(learn_err(&bad, &objects), Error::BadTime { sample: 0 });
    let mut bad = demo.clone();
    bad[5].t = bad[4].t;
    assert_eq!(
        learn_err(&bad, &objects),
        Error::TimeNotIncreasing { sample: 5 }
    );
    let mut bad = demo.clone();
    bad.swap(7, 8);
    assert_eq!(
        learn_err(&bad, &objects),
        Error::TimeNotIncreasing { sample: 8 }
    );

    // Poses and tool values.
    let mut bad = demo.clone();
    bad[6].pose.orientation = [0.0; 4];
    assert_eq!(
        learn_err(&bad, &objects),
        Error::BadSamplePose {
            sample: 6,
            fault: PoseFault::NotUnit
        }
    );
    let mut bad = demo.clone();
    bad[2].pose.orientation = [0.5, 0.5, 0.5, 0.6];
    assert_eq!(
        learn_err(&bad, &objects),
        Error::BadSamplePose {
            sample: 2,
            fault: PoseFault::NotUnit
        }
    );
    let mut bad = demo.clone();
    bad[9].pose.position[1] = f32::NAN;
    assert_eq!(
        learn_err(&bad, &objects),
        Error::BadSamplePose {
            sample: 9,
            fault: PoseFault::NonFinite
        }
    );
    let mut bad = demo.clone();
    bad[4].gripper = f32::NAN;
    assert_eq!(learn_err(&bad, &objects), Error::BadToolValue { sample: 4 });

    // Objects.
    let mut bad = objects.clone();
    bad[1].pose.orientation = [0.0; 4];
    assert_eq!(
        learn_err(&demo, &bad),
        Error::BadObjectPose {
            object: 1,
            fault: PoseFault::NotUnit
        }
    );
    let mut bad = objects.clone();
    bad[1].pose.position = objects[0].pose.position;
    assert_eq!(
        learn_err(&demo, &bad),
        Error::CoincidentFrames { a: 1, b: 2 }
    );
    let mut bad = objects.clone();
    bad[0].pose.position = demo[0].pose.position;
    assert_eq!(
        learn_err(&demo, &bad),
        Error::CoincidentFrames { a: 0, b: 1 }
    );

    // Thresholds.
    let mut bad = objects.clone();
    bad[1].radius = -0.01;
    assert_eq!(learn_err(&demo, &bad), Error::BadThreshold { frame: 2 });
    let mut bad = objects.clone();
    bad[0].radius = f32::NAN;
    assert_eq!(learn_err(&demo, &bad), Error::BadThreshold { frame: 1 });
    let mut bad = objects.clone();
    bad[1].d_max = Some(0.05);
    bad[1].d_blend = Some(0.04);
    assert_eq!(learn_err(&demo, &bad), Error::BadThreshold { frame: 2 });
    let mut bad = objects.clone();
    bad[0].radius = 0.0;
    bad[1].radius = 0.0;
    assert!(matches!(
        learn_err(&demo, &bad),
        Error::ZeroThreshold { .. }
    ));
    let mut program = boxed::<512, 8, 64>();
    let config = LearnConfig {
        up: [0.0; 3],
        ..Default::default()
    };
    assert_eq!(
        learn(&demo, &objects, &config, &mut program),
        Err(Error::BadConfig)
    );
    let config = LearnConfig {
        core_scale: -1.0,
        ..Default::default()
    };
    assert_eq!(
        learn(&demo, &objects, &config, &mut program),
        Err(Error::BadConfig)
    );

    // A custom distance that misbehaves.
    struct Broken;
    impl Distance for Broken {
        fn distance(&self, frame: &Frame, sample: &DemoSample) -> f32 {
            if sample.t > 0.025 && frame.name.as_str() == "o2" {
                f32::NAN
            } else {
                1.0
            }
        }
    }
    assert_eq!(
        learn_with(
            &demo,
            &objects,
            &LearnConfig::default(),
            &Broken,
            &mut program
        ),
        Err(Error::BadDistance {
            sample: 3,
            frame: 2
        })
    );
    assert!(program.samples().is_empty());
}

/// A valid program passes `validate`.
#[test]
fn learned_program_validates() {
    let program = learn_default(&good_demo(), &good_objects());
    assert_eq!(program.validate(), Ok(()));
    assert_eq!(program.samples().len(), good_demo().len());
}

/// Frame indices are `u8` with 255 meaning "no frame": at most 255 frames, whatever
/// the capacity `M`; the last one (254) is assigned like any other.
#[test]
fn at_most_255_frames() {
    let grid = |n: usize| -> Vec<SceneObject> {
        (0..n)
            .map(|i| {
                let p = [0.2 * (i % 20) as f32, 0.2 * (i / 20) as f32, 0.0];
                object(&format!("o{i}"), "cup", p, Q_IDENTITY, 0.01)
            })
            .collect()
    };
    let objects = grid(254);
    let target = objects[253].pose.position;
    let demo = polyline(&[[1.0, 1.0, 1.0], [target[0], target[1], 0.005]], 40);
    let mut program = Box::new(Program::<128, 300, 64>::new());
    learn(&demo, &objects, &LearnConfig::default(), &mut program).unwrap();
    assert_eq!(program.frames().len(), 255);
    let last = program.segments().last().unwrap();
    assert_eq!(last.kind, on(254));
    let objects = grid(255);
    assert_eq!(
        learn(&demo, &objects, &LearnConfig::default(), &mut program),
        Err(Error::TooManyFrames { capacity: 255 })
    );
}
