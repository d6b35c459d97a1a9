//! Reproduction: the stretch model, blending, matching, the adapt errors, the stream,
//! the tilt case and the motion meter.
// Index loops over sample ranges read closer to the paper's notation.
#![allow(clippy::needless_range_loop)]

use nalgebra::{UnitQuaternion, Vector3};
use teachonce_core::{
    adapt, learn, transfer_frame, AdaptConfig, BlendShape, Cursor, DemoSample, Error, LearnConfig,
    MotionMeter, PoseFault, SceneObject, SegmentKind, Setpoint, StartMapping, TransferFrame,
    TransferModel, TransferWindow, NO_FRAME,
};
use teachonce_tests::{
    angle_between, boxed, distance, object, pose, pose_bits, pose_ok, reproduce, sample,
    setpoint_bits, v64, Prog, Rigid, Q_DOWN, Q_IDENTITY,
};

const STRETCH_OFF: AdaptConfig = AdaptConfig {
    transfer: TransferModel::Stretch,
    blend: BlendShape::Off,
    window: TransferWindow::Tight,
    start: StartMapping::Rigid,
};

/// Start above and left of A, down to A, an arc (up, and sideways in y) over to B,
/// down onto B. 100 samples per leg, 10 ms apart; orientation turning about z on
/// the arc, gripper closing at A.
fn arc_demo() -> Vec<DemoSample> {
    let start = Vector3::new(-0.5, 0.0, 0.3);
    let a = Vector3::new(0.0, 0.0, 0.01);
    let b = Vector3::new(1.0, 0.0, 0.01);
    let mut out = Vec::new();
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let push = |out: &mut Vec<DemoSample>, p: Vector3<f64>, q: UnitQuaternion<f64>, g: f32| {
        let t = out.len() as f32 * 0.01;
        out.push(sample(
            t,
            [p.x as f32, p.y as f32, p.z as f32],
            teachonce_tests::q32(&q),
            g,
        ));
    };
    for i in 0..100 {
        let s = i as f64 / 99.0;
        push(&mut out, start + (a - start) * s, down, 0.08);
    }
    for i in 1..100 {
        let s = i as f64 / 99.0;
        let p = a
            + (b - a) * s
            + Vector3::new(
                0.0,
                0.1 * (std::f64::consts::PI * s).sin(),
                0.3 * (std::f64::consts::PI * s).sin(),
            );
        let q = UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            0.8 * (std::f64::consts::PI * s).sin(),
        ) * down;
        push(&mut out, p, q, 0.02);
    }
    out
}

fn arc_objects() -> Vec<SceneObject> {
    vec![
        object("a", "cup", [0.0, 0.0, 0.0], Q_IDENTITY, 0.02),
        object("b", "pad", [1.0, 0.0, 0.0], Q_IDENTITY, 0.02),
    ]
}

fn learn_arc() -> Box<Prog> {
    let mut program = boxed::<512, 8, 64>();
    learn(
        &arc_demo(),
        &arc_objects(),
        &LearnConfig::default(),
        &mut program,
    )
    .unwrap();
    program
}

fn transfer_segment(program: &Prog, from: u8, to: u8) -> (usize, usize) {
    let seg = program
        .segments()
        .iter()
        .find(|s| s.kind == SegmentKind::Transfer { from, to })
        .expect("transfer exists");
    (seg.first as usize, seg.last as usize)
}

fn frame_of(program: &Prog, scene: &[SceneObject], from: usize, to: usize) -> TransferFrame {
    let f = program.frames();
    let pose_of = |i: usize| {
        scene
            .iter()
            .find(|o| o.name == f[i].name)
            .map_or(f[i].pose, |o| o.pose)
    };
    let (p, s) = (pose_of(from), pose_of(to));
    transfer_frame(
        &p.point(),
        f[from].d_max,
        &s.point(),
        f[to].d_max,
        &Vector3::z(),
        &p.try_rotation().unwrap(),
    )
    .unwrap()
}

fn local(v: &TransferFrame, p: [f32; 3]) -> Vector3<f64> {
    let r: UnitQuaternion<f64> = nalgebra::convert(v.rotation);
    let o: Vector3<f64> = nalgebra::convert(v.origin.coords);
    r.inverse() * (v64(p) - o)
}

/// The paper's transfer model: a transfer between two objects whose distance
/// doubles (and whose line turns by 90 degrees) is stretched along the line only:
/// local x = a L becomes a L', local y and z are kept, orientations turn with V.
#[test]
fn stretch_scales_local_x_and_keeps_y_z() {
    let program = learn_arc();
    let (first, last) = transfer_segment(&program, 1, 2);
    assert!(last - first > 50);
    let d_max = program.frames()[1].d_max;
    assert!(
        (d_max - 0.08).abs() < 1e-6,
        "d_max = min(2 * 0.04, o_min) = 0.08"
    );
    let mut scene = arc_objects();
    scene[1].pose.position = [0.0, 2.0, 0.0]; // distance 1 -> 2, line along y
    let adapted = adapt(&program, &program.frames()[0].pose, &scene, &STRETCH_OFF).unwrap();
    assert_eq!(adapted.report().moved_frames, 1);
    assert_eq!(adapted.report().squashed_transfers, 0);
    let v = frame_of(&program, &arc_objects(), 1, 2);
    let v_new = frame_of(&program, &scene, 1, 2);
    assert!((v.length - (1.0 - 2.0 * d_max)).abs() < 1e-6);
    assert!((v_new.length - (2.0 - 2.0 * d_max)).abs() < 1e-6);
    let demo = arc_demo();
    for j in first..=last {
        let out = adapted.sample(j).unwrap();
        let l = local(&v, demo[j].pose.position);
        let l_new = local(&v_new, out.pose.position);
        let a = l.x / f64::from(v.length);
        assert!(
            (l_new.x - a * f64::from(v_new.length)).abs() < 1e-5,
            "x at {j}"
        );
        assert!(
            (l_new.y - l.y).abs() < 1e-5 && (l_new.z - l.z).abs() < 1e-5,
            "y, z at {j}"
        );
        // Orientation: V' V^-1 q, here a turn of 90 degrees about z.
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let want = turn * teachonce_tests::uq(demo[j].pose.orientation);
        assert!(
            angle_between(out.pose.orientation, teachonce_tests::q32(&want)) < 1e-5,
            "orientation at {j}"
        );
        assert_eq!(
            out.gripper.to_bits(),
            program.samples()[j].sample.gripper.to_bits()
        );
    }
    // Object segments move rigidly with their frame: B kept its orientation, so its
    // samples are translated by B's move, (-1, 2, 0).
    let on_b = program.segments().last().unwrap();
    assert_eq!(on_b.kind, SegmentKind::Object { frame: 2 });
    let g = Rigid::about([0.0, 0.0, 1.0], 0.0, [-1.0, 2.0, 0.0]);
    for j in on_b.first as usize..=on_b.last as usize {
        let out = adapted.sample(j).unwrap();
        let stored = program.samples()[j].sample.pose;
        assert!(distance(out.pose.position, g.apply(&stored).position) < 1e-6);
    }
}

/// Hulls overlapping in the new scene (`L' <= 0`): squashed to the cut point, with a
/// report, and finite.
#[test]
fn stretch_squashes_when_hulls_overlap() {
    let program = learn_arc();
    let (first, last) = transfer_segment(&program, 1, 2);
    let mut scene = arc_objects();
    scene[1].pose.position = [0.1, 0.0, 0.0]; // 0.1 < 2 d_max = 0.16
    for blend in [
        BlendShape::Off,
        BlendShape::PaperSigmoid,
        BlendShape::NormalisedSigmoid,
    ] {
        let config = AdaptConfig {
            blend,
            ..STRETCH_OFF
        };
        let adapted = adapt(&program, &arc_demo()[0].pose, &scene, &config).unwrap();
        assert_eq!(adapted.report().squashed_transfers, 1);
        let out = reproduce(&adapted);
        assert!(out.iter().all(|s| pose_ok(&s.pose, 1e-4)));
        if blend == BlendShape::Off {
            let v_new = frame_of(&program, &scene, 1, 2);
            assert!(v_new.length <= 0.0);
            for s in &out[first..=last] {
                assert!(local(&v_new, s.pose.position).x.abs() < 1e-6);
            }
        }
    }
}

/// Blending: a transfer sample in the band of an unmoved frame, with the other frame
/// moved, lies between the rigid (here: unchanged) result and the transfer result,
/// at the blend shape's weight.
#[test]
fn blend_lies_between_the_two_maps() {
    let program = learn_arc();
    let banded: Vec<usize> = program
        .samples()
        .iter()
        .enumerate()
        .filter(|(_, s)| s.blend_frame == 1)
        .map(|(j, _)| j)
        .collect();
    assert!(banded.len() >= 2, "samples in A's band: {banded:?}");
    let mut scene = arc_objects();
    scene[1].pose.position = [0.6, 0.5, 0.0];
    scene[1].pose.orientation =
        teachonce_tests::q32(&UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.0));
    let demo = arc_demo();
    let off = adapt(&program, &demo[0].pose, &scene, &STRETCH_OFF).unwrap();
    for blend in [BlendShape::PaperSigmoid, BlendShape::NormalisedSigmoid] {
        let config = AdaptConfig {
            blend,
            ..STRETCH_OFF
        };
        let blended = adapt(&program, &demo[0].pose, &scene, &config).unwrap();
        for &j in &banded {
            let s = &program.samples()[j];
            assert!(matches!(
                program.segments()[s.segment as usize].kind,
                SegmentKind::Transfer { .. }
            ));
            let w = f64::from(blend.weight(s.blend_d_norm));
            assert!(w > 0.0 && w < 1.0);
            let rigid = s.sample.pose; // A did not move
            let transfer = off.sample(j).unwrap().pose;
            let got = blended.sample(j).unwrap().pose;
            let want = v64(rigid.position) + (v64(transfer.position) - v64(rigid.position)) * w;
            assert!((v64(got.position) - want).norm() < 1e-6, "position at {j}");
            let whole = angle_between(rigid.orientation, transfer.orientation);
            let part = angle_between(rigid.orientation, got.orientation);
            let rest = angle_between(got.orientation, transfer.orientation);
            assert!((part - w * whole).abs() < 1e-5 && (part + rest - whole).abs() < 1e-5);
        }
        // Outside the bands nothing is blended.
        for (j, s) in program.samples().iter().enumerate() {
            if s.blend_frame == NO_FRAME {
                assert_eq!(
                    pose_bits(&blended.sample(j).unwrap().pose),
                    pose_bits(&off.sample(j).unwrap().pose)
                );
            }
        }
    }
}

/// The two-frame model is exactly equivariant under a tilt; the stretch model is
/// not on transfers: the new transfer frame keeps its z up, so the transfer is
/// rolled by the tilt about its own line. Here the line is along x and the tilt is
/// about x, so the roll is the whole tilt, 0.3 rad.
#[test]
fn tilt_rolls_stretched_transfers_only() {
    let program = learn_arc();
    let demo = arc_demo();
    let g = Rigid::about([1.0, 0.0, 0.0], 0.3, [0.1, 0.2, 0.0]);
    let mut scene = arc_objects();
    scene[1].pose.position = [1.5, 0.0, 0.0];
    let moved: Vec<SceneObject> = scene.iter().map(|o| g.apply_object(o)).collect();
    let start = demo[0].pose;
    let (first, last) = transfer_segment(&program, 1, 2);
    for transfer in [TransferModel::Stretch, TransferModel::TwoFrame] {
        let config = AdaptConfig {
            transfer,
            ..STRETCH_OFF
        };
        let a = reproduce(&adapt(&program, &start, &scene, &config).unwrap());
        let b = reproduce(&adapt(&program, &g.apply(&start), &moved, &config).unwrap());
        let mut worst: f64 = 0.0;
        for j in first..=last {
            worst = worst.max(angle_between(
                g.apply(&a[j].pose).orientation,
                b[j].pose.orientation,
            ));
        }
        match transfer {
            TransferModel::TwoFrame => assert!(worst < 1e-4, "{worst}"),
            TransferModel::Stretch => assert!((worst - 0.3).abs() < 1e-4, "{worst}"),
        }
        // The sample at the top of the arc is 0.3 m above and 0.1 m beside the line:
        // rolled by 0.3 rad it moves by 2 sin(0.15) * |(y, z)|.
        let top = (first + last) / 2;
        let off = distance(g.apply(&a[top].pose).position, b[top].pose.position);
        match transfer {
            TransferModel::TwoFrame => assert!(off < 1e-5),
            TransferModel::Stretch => assert!(off > 0.05, "{off}"),
        }
    }
}

fn two_cups() -> (Vec<DemoSample>, Vec<SceneObject>) {
    let objects = vec![
        object("cup_a", "cup", [0.5, 0.0, 0.0], Q_IDENTITY, 0.02),
        object("cup_b", "cup", [0.5, 0.5, 0.0], Q_IDENTITY, 0.02),
    ];
    let mut demo = Vec::new();
    let pts = [[0.0, 0.0, 0.5], [0.5, 0.0, 0.01], [0.5, 0.5, 0.01]];
    for (k, pair) in pts.windows(2).enumerate() {
        for i in 0..50 {
            let s = i as f32 / 50.0;
            let p = [
                pair[0][0] + (pair[1][0] - pair[0][0]) * s,
                pair[0][1] + (pair[1][1] - pair[0][1]) * s,
                pair[0][2] + (pair[1][2] - pair[0][2]) * s + 0.2 * (std::f32::consts::PI * s).sin(),
            ];
            demo.push(sample((k * 50 + i) as f32 * 0.01, p, Q_DOWN, 0.0));
        }
    }
    demo.push(sample(1.0, pts[2], Q_DOWN, 0.0));
    (demo, objects)
}

fn outputs(program: &Prog, start: &teachonce_core::Pose, scene: &[SceneObject]) -> Vec<Setpoint> {
    reproduce(&adapt(program, start, scene, &AdaptConfig::default()).unwrap())
}

/// Matching: by name (and kind) first, then by kind in order; extra objects of a
/// known kind are ignored.
#[test]
fn matching_names_first_then_kind() {
    let (demo, objects) = two_cups();
    let mut program = boxed::<512, 8, 64>();
    learn(&demo, &objects, &LearnConfig::default(), &mut program).unwrap();
    let start = demo[0].pose;
    let place_a = [0.3, -0.2, 0.0];
    let place_b = [0.2, 0.6, 0.0];
    let named = vec![
        object("cup_a", "cup", place_a, Q_IDENTITY, 0.02),
        object("cup_b", "cup", place_b, Q_IDENTITY, 0.02),
    ];
    let reference = outputs(&program, &start, &named);
    let bits = |v: &[Setpoint]| v.iter().map(setpoint_bits).collect::<Vec<_>>();
    // Listed the other way round: names decide.
    let swapped = vec![named[1].clone(), named[0].clone()];
    assert_eq!(bits(&outputs(&program, &start, &swapped)), bits(&reference));
    // Unknown names: by kind, in the scene's order (first unused cup to frame 1).
    let anonymous = vec![
        object("x", "cup", place_a, Q_IDENTITY, 0.02),
        object("y", "cup", place_b, Q_IDENTITY, 0.02),
    ];
    assert_eq!(
        bits(&outputs(&program, &start, &anonymous)),
        bits(&reference)
    );
    let anonymous_swapped = vec![anonymous[1].clone(), anonymous[0].clone()];
    assert_ne!(
        bits(&outputs(&program, &start, &anonymous_swapped)),
        bits(&reference)
    );
    // A name match takes its object first, the other frame gets the remaining cup.
    let mixed = vec![
        object("other", "cup", place_b, Q_IDENTITY, 0.02),
        object("cup_a", "cup", place_a, Q_IDENTITY, 0.02),
    ];
    assert_eq!(bits(&outputs(&program, &start, &mixed)), bits(&reference));
    // An extra cup is ignored.
    let mut extra = named.clone();
    extra.push(object("cup_c", "cup", [0.9, 0.9, 0.0], Q_IDENTITY, 0.02));
    assert_eq!(bits(&outputs(&program, &start, &extra)), bits(&reference));
}

/// Every adapt / output error names its culprit.
#[test]
fn adapt_errors_carry_culprits() {
    let (demo, objects) = two_cups();
    let mut program = boxed::<512, 8, 64>();
    learn(&demo, &objects, &LearnConfig::default(), &mut program).unwrap();
    let start = demo[0].pose;
    let config = AdaptConfig::default();
    // A cup missing: the second frame (cup_b) has no object.
    assert_eq!(
        adapt(&program, &start, &objects[..1], &config).err(),
        Some(Error::MissingObject { frame: 2 })
    );
    assert_eq!(
        adapt(&program, &start, &[], &config).err(),
        Some(Error::MissingObject { frame: 1 })
    );
    let mut unknown = objects.clone();
    unknown.push(object("bowl", "bowl", [0.0, 1.0, 0.0], Q_IDENTITY, 0.02));
    assert_eq!(
        adapt(&program, &start, &unknown, &config).err(),
        Some(Error::UnknownObjectKind { object: 2 })
    );
    let mut bad = objects.clone();
    bad[1].pose.orientation = [0.0; 4];
    assert_eq!(
        adapt(&program, &start, &bad, &config).err(),
        Some(Error::BadObjectPose {
            object: 1,
            fault: PoseFault::NotUnit
        })
    );
    assert_eq!(
        adapt(
            &program,
            &pose([f32::NAN, 0.0, 0.0], Q_DOWN),
            &objects,
            &config
        )
        .err(),
        Some(Error::BadStartPose {
            fault: PoseFault::NonFinite
        })
    );
    // Coincident frames in the new scene: the stretch model has no transfer frame.
    let mut on_top = objects.clone();
    on_top[0].pose.position = start.position;
    assert_eq!(
        adapt(&program, &start, &on_top, &STRETCH_OFF).err(),
        Some(Error::CoincidentFrames { a: 0, b: 1 })
    );
    let adapted = adapt(&program, &start, &objects, &config).unwrap();
    for rate in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        assert_eq!(adapted.resample_len(rate), Err(Error::BadRate));
        assert_eq!(adapted.resample_into(rate, &mut []), Err(Error::BadRate));
    }
    let n = adapted.len();
    assert_eq!(adapted.sample(n), Err(Error::SampleOutOfRange { index: n }));
    let mut short = vec![adapted.sample(0).unwrap(); n - 1];
    assert_eq!(
        adapted.reproduce_into(&mut short),
        Err(Error::OutputTooSmall { needed: n })
    );
    let needed = adapted.resample_len(100.0).unwrap();
    let mut short = vec![adapted.sample(0).unwrap(); needed - 1];
    assert_eq!(
        adapted.resample_into(100.0, &mut short),
        Err(Error::OutputTooSmall { needed })
    );
}

/// The stream interpolates between reproduced samples and clamps at the ends; the
/// batch at the demo's own rate ends on the last sample.
#[test]
fn stream_interpolates_and_clamps() {
    let (demo, objects) = two_cups();
    let mut program = boxed::<512, 8, 64>();
    learn(&demo, &objects, &LearnConfig::default(), &mut program).unwrap();
    let mut scene = objects.clone();
    scene[0].pose.position = [0.4, -0.1, 0.0];
    let adapted = adapt(&program, &demo[0].pose, &scene, &AdaptConfig::default()).unwrap();
    let mut cursor = Cursor::default();
    let first = adapted.sample(0).unwrap();
    let last = adapted.sample(adapted.len() - 1).unwrap();
    assert_eq!(
        setpoint_bits(&adapted.setpoint_at(&mut cursor, -5.0).unwrap()),
        setpoint_bits(&first)
    );
    assert_eq!(
        setpoint_bits(&adapted.setpoint_at(&mut cursor, f32::NAN).unwrap()),
        setpoint_bits(&first)
    );
    assert_eq!(
        setpoint_bits(&adapted.setpoint_at(&mut cursor, 99.0).unwrap()),
        setpoint_bits(&last)
    );
    for j in 0..adapted.len() - 1 {
        let (a, b) = (adapted.sample(j).unwrap(), adapted.sample(j + 1).unwrap());
        let t = 0.5 * (a.t + b.t);
        let mid = adapted.setpoint_at(&mut cursor, t).unwrap();
        assert_eq!(mid.t, t);
        let want = (v64(a.pose.position) + v64(b.pose.position)) * 0.5;
        assert!((v64(mid.pose.position) - want).norm() < 1e-6);
        let whole = angle_between(a.pose.orientation, b.pose.orientation);
        assert!(
            (angle_between(a.pose.orientation, mid.pose.orientation) - 0.5 * whole).abs() < 1e-5
        );
        assert_eq!(mid.segment, a.segment);
    }
    // 100 samples 10 ms apart at 100 Hz: the grid hits every sample.
    let mut out = vec![first; adapted.resample_len(100.0).unwrap()];
    let count = adapted.resample_into(100.0, &mut out).unwrap();
    assert_eq!(count, adapted.len());
    assert_eq!(setpoint_bits(out.last().unwrap()), setpoint_bits(&last));
}

/// The last resampled setpoint is the last sample, also when `t_0 + (t_end - t_0)`
/// does not round back to `t_end` (a negative start time).
#[test]
fn resample_ends_on_the_last_sample() {
    let (mut demo, objects) = two_cups();
    // Here t0 + (t_end - t0) is one ulp below t_end.
    let (t0, t_end) = (-1.055_719_4f32, 0.394_736_92f32);
    assert_ne!(t0 + (t_end - t0), t_end);
    let n = demo.len();
    for (j, s) in demo.iter_mut().enumerate() {
        s.t = if j + 1 == n {
            t_end
        } else {
            t0 + j as f32 * 0.0143
        };
    }
    let mut program = boxed::<512, 8, 64>();
    learn(&demo, &objects, &LearnConfig::default(), &mut program).unwrap();
    let mut scene = objects.clone();
    scene[1].pose.position = [0.6, 0.4, 0.0];
    let adapted = adapt(&program, &demo[0].pose, &scene, &AdaptConfig::default()).unwrap();
    let last = adapted.sample(adapted.len() - 1).unwrap();
    for rate in [7.0f32, 33.3, 100.0, 250.0, 1000.0] {
        let mut out = vec![last; adapted.resample_len(rate).unwrap()];
        adapted.resample_into(rate, &mut out).unwrap();
        let end = out.last().unwrap();
        assert_eq!(setpoint_bits(end), setpoint_bits(&last), "rate {rate}");
        assert!(out.windows(2).all(|w| w[0].t < w[1].t), "rate {rate}");
    }
}

/// Near-coincident frames near the origin (their distance squared underflows f32)
/// and frames far apart (up to the `MAX_COORDINATE` bound) still give unit, finite
/// outputs with the stretch model.
#[test]
fn stretch_frames_at_extreme_distances() {
    let demo: Vec<DemoSample> = (0..60)
        .map(|j| {
            let s = j as f32 / 59.0;
            sample(
                j as f32 * 0.02,
                [
                    0.5 * s,
                    0.0,
                    0.5 - 0.45 * s + 0.2 * (std::f32::consts::PI * s).sin(),
                ],
                Q_DOWN,
                0.0,
            )
        })
        .collect();
    let objects = [object("a", "cup", [0.5, 0.0, 0.05], Q_IDENTITY, 0.02)];
    let mut program = boxed::<512, 8, 64>();
    learn(&demo, &objects, &LearnConfig::default(), &mut program).unwrap();
    for (start, obj) in [
        ([0.0f32, 0.0, 0.0], [1e-22f32, 0.0, 0.0]),
        ([0.0, 0.0, 0.0], [3e-20, 2e-20, 1e-21]),
        ([0.0, 0.0, 0.0], [0.0, 0.0, 1e-25]),
        ([1e4, 0.0, 0.0], [-1e4, 0.0, 0.0]),
        ([1e4, 1e4, 1e4], [1e4, -1e4, 0.0]),
    ] {
        let mut scene = objects.to_vec();
        scene[0].pose.position = obj;
        for config in [AdaptConfig::PAPER, STRETCH_OFF, AdaptConfig::default()] {
            let adapted = adapt(&program, &pose(start, Q_DOWN), &scene, &config).unwrap();
            for s in reproduce(&adapted) {
                assert!(
                    pose_ok(&s.pose, 1e-4),
                    "{start:?} {obj:?} {config:?}: {s:?}"
                );
            }
        }
    }
}

/// Coordinates near the f32 limit: frames 6e38 apart. KNOWN FAILURE (reported): the
/// two-frame model interpolates between maps whose difference overflows and
/// returns infinite positions; the stretch model refuses with `CoincidentFrames`,
/// which named the wrong cause. Now the core refuses coordinates beyond
/// `MAX_COORDINATE` (10 km) as `PoseFault::OutOfRange`.
#[test]
fn coordinates_near_f32_max_are_finite_or_refused() {
    let demo: Vec<DemoSample> = (0..60)
        .map(|j| {
            let s = j as f32 / 59.0;
            sample(j as f32 * 0.02, [0.5 * s, 0.0, 0.5 - 0.45 * s], Q_DOWN, 0.0)
        })
        .collect();
    let objects = [object("a", "cup", [0.5, 0.0, 0.05], Q_IDENTITY, 0.02)];
    let mut program = boxed::<512, 8, 64>();
    learn(&demo, &objects, &LearnConfig::default(), &mut program).unwrap();
    let mut scene = objects.to_vec();
    scene[0].pose.position = [-3e38, 0.0, 0.0];
    let refused = adapt(
        &program,
        &pose([3e38, 0.0, 0.0], Q_DOWN),
        &scene,
        &AdaptConfig::default(),
    );
    assert!(
        matches!(
            refused,
            Err(Error::BadStartPose {
                fault: PoseFault::OutOfRange
            })
        ),
        "{:?}",
        refused.map(|a| a.report())
    );
    // Just inside the bound everything stays finite.
    scene[0].pose.position = [-teachonce_core::MAX_COORDINATE, 0.0, 0.0];
    let adapted = adapt(
        &program,
        &pose([teachonce_core::MAX_COORDINATE, 0.0, 0.0], Q_DOWN),
        &scene,
        &AdaptConfig::default(),
    )
    .unwrap();
    for s in reproduce(&adapted) {
        assert!(pose_ok(&s.pose, 1e-4), "{s:?}");
    }
}

/// A task in free space (no object: one `f_0` segment), a figure eight written on a
/// table with the tool pointing down: a start turned by 40 degrees about the tool's
/// own axis (and moved) moves the figure with the start and does not turn it; the
/// orientations carry the start's turn. The paper's rigid start frame turns it by
/// the 40 degrees, and the unchanged start gives the demonstration back bit for bit.
#[test]
fn turned_grip_does_not_turn_a_free_space_task() {
    let down = teachonce_tests::uq(Q_DOWN);
    let demo: Vec<DemoSample> = (0..200)
        .map(|i| {
            let s = std::f32::consts::TAU * i as f32 / 199.0;
            let p = [0.5 + 0.1 * s.sin(), 0.05 * (2.0 * s).sin(), 0.1];
            sample(i as f32 * 0.01, p, Q_DOWN, 0.0)
        })
        .collect();
    let mut program = boxed::<512, 8, 64>();
    learn(&demo, &[], &LearnConfig::default(), &mut program).unwrap();
    let twist = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 40f64.to_radians());
    let offset = [0.05f32, -0.1, 0.02];
    let f_0 = program.frames()[0].pose.position;
    let start_position: [f32; 3] = std::array::from_fn(|k| f_0[k] + offset[k]);
    let start = pose(start_position, teachonce_tests::q32(&(down * twist)));
    let turned = reproduce(&adapt(&*program, &start, &[], &AdaptConfig::default()).unwrap());
    for (j, (out, d)) in turned.iter().zip(program.samples()).enumerate() {
        let moved: [f32; 3] = std::array::from_fn(|k| d.sample.pose.position[k] + offset[k]);
        assert!(
            distance(out.pose.position, moved) < 1e-6,
            "sample {j} turned"
        );
        assert!(angle_between(out.pose.orientation, start.orientation) < 1e-5);
    }
    let paper = AdaptConfig {
        start: StartMapping::Rigid,
        ..AdaptConfig::default()
    };
    let rigid = reproduce(&adapt(&*program, &start, &[], &paper).unwrap());
    // The far end of the figure (0.1 m from the start) swings by 2 sin(20 deg) 0.1 m.
    let swing = rigid
        .iter()
        .zip(&turned)
        .map(|(r, t)| distance(r.pose.position, t.pose.position))
        .fold(0.0, f64::max);
    assert!(
        (swing - 2.0 * 20f64.to_radians().sin() * 0.1).abs() < 2e-3,
        "{swing}"
    );
    let f_0 = program.frames()[0].pose;
    let own = reproduce(&adapt(&*program, &f_0, &[], &AdaptConfig::default()).unwrap());
    for (out, d) in own.iter().zip(program.samples()) {
        assert_eq!(pose_bits(&out.pose), pose_bits(&d.sample.pose));
    }
}

/// Tool operations are copied, never transformed.
#[test]
fn gripper_is_copied() {
    let program = learn_arc();
    let demo = arc_demo();
    let mut scene = arc_objects();
    scene[0].pose.position = [0.1, 0.3, 0.0];
    scene[1].pose.position = [0.9, -0.4, 0.1];
    for config in [AdaptConfig::PAPER, AdaptConfig::default()] {
        let out = reproduce(&adapt(&program, &demo[0].pose, &scene, &config).unwrap());
        for (s, d) in out.iter().zip(program.samples()) {
            assert_eq!(s.gripper.to_bits(), d.sample.gripper.to_bits());
            assert_eq!(s.t.to_bits(), d.sample.t.to_bits());
        }
    }
}

/// The motion meter on known motions.
#[test]
fn motion_meter_known_motions() {
    // A line at 0.5 m/s, 100 Hz and 1 kHz.
    for dt in [0.01f32, 0.001] {
        let mut meter = MotionMeter::new();
        for j in 0..200 {
            let t = j as f32 * dt;
            meter.push(t, &pose([0.1 + 0.5 * t, 0.2, 0.3], Q_DOWN));
        }
        let stats = meter.stats();
        assert!((stats.peak_speed - 0.5).abs() < 2e-3, "dt {dt}: {stats:?}");
        assert!(stats.peak_angular_speed < 1e-3, "dt {dt}: {stats:?}");
    }
    // A turn at 1 rad/s about z (and about a tilted axis).
    for axis in [
        Vector3::z_axis(),
        nalgebra::Unit::new_normalize(Vector3::new(1.0, -2.0, 0.5)),
    ] {
        let mut meter = MotionMeter::new();
        for j in 0..300 {
            let t = f64::from(j) * 0.01;
            let q = UnitQuaternion::from_axis_angle(&axis, t);
            meter.push(t as f32, &pose([0.3, 0.0, 0.4], teachonce_tests::q32(&q)));
        }
        let stats = meter.stats();
        assert!((stats.peak_angular_speed - 1.0).abs() < 1e-3, "{stats:?}");
        assert!(stats.peak_angular_acceleration < 0.5, "{stats:?}");
        assert!(stats.peak_speed < 1e-6);
    }
    // Constant acceleration 2 m/s^2 from rest.
    let mut meter = MotionMeter::new();
    for j in 0..100 {
        let t = j as f32 * 0.01;
        meter.push(t, &pose([t * t, 0.0, 0.0], Q_IDENTITY));
    }
    let stats = meter.stats();
    assert!((stats.peak_acceleration - 2.0).abs() < 0.05, "{stats:?}");
    assert!((stats.peak_speed - 2.0 * 0.985).abs() < 0.02, "{stats:?}");
    // Repeated times and invalid poses are skipped.
    let mut meter = MotionMeter::new();
    meter.push(0.0, &pose([0.0; 3], Q_IDENTITY));
    meter.push(0.0, &pose([1.0, 0.0, 0.0], Q_IDENTITY));
    meter.push(0.5, &pose([9.0, 0.0, 0.0], [0.0; 4]));
    meter.push(1.0, &pose([0.5, 0.0, 0.0], Q_IDENTITY));
    assert!(
        (meter.stats().peak_speed - 0.5).abs() < 1e-6,
        "{:?}",
        meter.stats()
    );
}

/// Objects given in a different order and a moved scene: the report counts moved
/// frames; an unmoved frame's object segments come back bit for bit.
#[test]
fn unmoved_frames_are_exact_in_a_moved_scene() {
    let program = learn_arc();
    let mut scene = arc_objects();
    scene[1].pose.position = [1.2, 0.3, 0.0];
    scene.reverse();
    for config in [AdaptConfig::PAPER, STRETCH_OFF] {
        let adapted = adapt(&program, &program.frames()[0].pose, &scene, &config).unwrap();
        assert_eq!(adapted.report().moved_frames, 1);
        for seg in program.segments() {
            if let SegmentKind::Object { frame: 0 | 1 } = seg.kind {
                for j in seg.first as usize..=seg.last as usize {
                    let s = adapted.sample(j).unwrap();
                    assert_eq!(
                        pose_bits(&s.pose),
                        pose_bits(&program.samples()[j].sample.pose)
                    );
                }
            }
        }
    }
}

/// The shortest demonstrations: one sample (a single f_0 segment) and two.
#[test]
fn one_and_two_sample_demonstrations() {
    let objects = arc_objects();
    let mut scene = objects.clone();
    scene[0].pose.position = [0.2, 0.1, 0.0];
    for n in [1usize, 2] {
        let demo: Vec<DemoSample> = arc_demo().into_iter().take(n).collect();
        let mut program = boxed::<512, 8, 64>();
        learn(&demo, &objects, &LearnConfig::default(), &mut program).unwrap();
        assert_eq!(program.segments().len(), 1);
        for config in [AdaptConfig::PAPER, AdaptConfig::default()] {
            let start = teachonce_core::Pose {
                position: [0.3, 0.3, 0.3],
                ..demo[0].pose
            };
            let adapted = adapt(&program, &start, &scene, &config).unwrap();
            let first = adapted.sample(0).unwrap().pose;
            assert!(distance(first.position, start.position) < 1e-6);
            assert!(angle_between(first.orientation, start.orientation) < 1e-5);
            let len = adapted.resample_len(100.0).unwrap();
            let mut out = vec![adapted.sample(0).unwrap(); len];
            assert_eq!(adapted.resample_into(100.0, &mut out).unwrap(), len);
            assert_eq!(
                setpoint_bits(out.last().unwrap()),
                setpoint_bits(&adapted.sample(n - 1).unwrap())
            );
            assert!(out.iter().all(|s| pose_ok(&s.pose, 1e-4)));
        }
    }
}

/// Quaternions are accepted within `UNIT_TOLERANCE` of unit length and stored
/// normalised on the compact encoding's grid: an unmoved frame returns the stored
/// bits, a moved frame returns unit quaternions.
#[test]
fn near_unit_quaternions_pass_through_unmoved_frames_only() {
    let mut demo = arc_demo();
    let scale = 1.0 + 0.9 * teachonce_core::UNIT_TOLERANCE;
    for s in &mut demo {
        for c in &mut s.pose.orientation {
            *c *= scale;
        }
    }
    let mut program = boxed::<512, 8, 64>();
    learn(&demo, &arc_objects(), &LearnConfig::default(), &mut program).unwrap();
    let own = adapt(
        &program,
        &program.frames()[0].pose,
        &arc_objects(),
        &AdaptConfig::PAPER,
    )
    .unwrap();
    let s = own.sample(0).unwrap();
    assert_eq!(
        pose_bits(&s.pose),
        pose_bits(&program.samples()[0].sample.pose)
    );
    assert!(teachonce_tests::quat_norm_error(s.pose.orientation) < 1e-6);
    let mut scene = arc_objects();
    scene[0].pose.position = [0.1, 0.1, 0.0];
    scene[1].pose.position = [0.9, 0.3, 0.0];
    let start = pose([-0.4, 0.1, 0.3], Q_DOWN);
    for config in [AdaptConfig::PAPER, AdaptConfig::default()] {
        let moved = adapt(&program, &start, &scene, &config).unwrap();
        for s in reproduce(&moved) {
            assert!(pose_ok(&s.pose, 1e-5), "{s:?}");
        }
    }
}
