//! Properties of learning and reproduction over random demonstrations and scenes
//! (1000+ cases each).
// Index loops over sample ranges read closer to the paper's notation.
#![allow(clippy::needless_range_loop)]

use proptest::prelude::*;
use teachonce_core::method::compact::quantise_sample;
use teachonce_core::{
    adapt, grid_time, learn, transfer_frame, AdaptConfig, BlendShape, Cursor, Distance, Euclidean,
    LearnConfig, Mapping, Pose, SegmentKind, Setpoint, StartMapping, TransferModel, TransferWindow,
    NO_FRAME,
};
use teachonce_tests::{
    angle_between, arb_degenerate_scene, arb_demo_case, arb_scene, arb_wild_case, boxed, distance,
    pose_bits, pose_ok, reproduce, setpoint_bits, stored_bits, v64, DemoCase, Prog, Rigid,
};

/// Every transfer model with every blend shape, and for the two-frame model every
/// window.
fn all_configs() -> Vec<AdaptConfig> {
    let blends = [
        BlendShape::Off,
        BlendShape::PaperSigmoid,
        BlendShape::NormalisedSigmoid,
    ];
    let windows = [
        TransferWindow::Tight,
        TransferWindow::SpeedBounded { speed_ratio: 2.0 },
        TransferWindow::SpeedBounded { speed_ratio: 1.2 },
        TransferWindow::Widest,
    ];
    let starts = [
        StartMapping::Rigid,
        AdaptConfig::default().start,
        StartMapping::TurnWithNext { heading_share: 1.0 },
    ];
    let mut out = vec![AdaptConfig::default(), AdaptConfig::PAPER];
    for start in starts {
        for blend in blends {
            out.push(AdaptConfig {
                transfer: TransferModel::Stretch,
                blend,
                window: TransferWindow::Tight,
                start,
            });
            for window in windows {
                out.push(AdaptConfig {
                    transfer: TransferModel::TwoFrame,
                    blend,
                    window,
                    start,
                });
            }
        }
    }
    out
}

const TOL_M: f64 = 1e-4;
const TOL_RAD: f64 = 1e-4;

fn learned(case: &DemoCase, config: &LearnConfig) -> Option<Box<Prog>> {
    let mut program = boxed::<512, 8, 64>();
    learn(&case.demo, &case.objects, config, &mut program).ok()?;
    Some(program)
}

/// Property 1 for one program: adapting to the demonstration's own start and objects
/// (objects listed in reverse order, so that matching has to work) gives every
/// sample back bit for bit, directly and through the stream at the demo's times.
fn check_identity(program: &Prog, case: &DemoCase) -> Result<(), TestCaseError> {
    let mut scene = case.objects.clone();
    scene.reverse();
    for config in all_configs() {
        // The program's start frame: the first sample on the compact encoding's grid.
        let start = program.frames()[0].pose;
        let adapted = adapt(program, &start, &scene, &config)
            .map_err(|e| TestCaseError::fail(format!("adapt: {e:?}")))?;
        prop_assert_eq!(adapted.report().moved_frames, 0);
        prop_assert_eq!(adapted.report().squashed_transfers, 0);
        let mut cursor = Cursor::default();
        for (j, stored) in program.samples().iter().enumerate() {
            let s = adapted
                .sample(j)
                .map_err(|e| TestCaseError::fail(format!("{e:?}")))?;
            prop_assert_eq!(
                setpoint_bits(&s),
                stored_bits(stored),
                "sample {} {:?}",
                j,
                config
            );
            // The program holds the demonstration on the compact encoding's grid.
            let quantised = quantise_sample(&case.demo[j], j)
                .map_err(|e| TestCaseError::fail(format!("{e:?}")))?;
            prop_assert_eq!(pose_bits(&s.pose), pose_bits(&quantised.pose));
            prop_assert_eq!(s.gripper.to_bits(), quantised.gripper.to_bits());
            let streamed = adapted
                .setpoint_at(&mut cursor, stored.sample.t)
                .map_err(|e| TestCaseError::fail(format!("{e:?}")))?;
            prop_assert_eq!(
                setpoint_bits(&streamed),
                setpoint_bits(&s),
                "stream at t_{}",
                j
            );
            let fresh = adapted
                .setpoint_at(&mut Cursor::default(), stored.sample.t)
                .map_err(|e| TestCaseError::fail(format!("{e:?}")))?;
            prop_assert_eq!(setpoint_bits(&fresh), setpoint_bits(&s), "fresh at t_{}", j);
        }
    }
    Ok(())
}

/// Property 5 for one program, against an independent model of `U` and `W`.
fn check_segments(program: &Prog, core_scale: f32) -> Result<(), TestCaseError> {
    let samples = program.samples();
    let segments = program.segments();
    let frames = program.frames();
    let n = samples.len();
    prop_assert!(!segments.is_empty());
    prop_assert_eq!(segments[0].first, 0);
    prop_assert_eq!(segments[segments.len() - 1].last as usize, n - 1);
    for pair in segments.windows(2) {
        prop_assert_eq!(pair[1].first, pair[0].last + 1);
        prop_assert_ne!(pair[1].kind, pair[0].kind, "adjacent segments of one kind");
    }
    for (k, seg) in segments.iter().enumerate() {
        prop_assert!(seg.first <= seg.last);
        for j in seg.first..=seg.last {
            prop_assert_eq!(samples[j as usize].segment as usize, k, "sample {}", j);
        }
        match seg.kind {
            SegmentKind::Object { frame } => {
                prop_assert!((frame as usize) < frames.len());
                for j in seg.first..=seg.last {
                    prop_assert_eq!(samples[j as usize].blend_frame, NO_FRAME);
                }
            }
            SegmentKind::Transfer { from, to } => {
                prop_assert_ne!(from, to);
                prop_assert!(k > 0 && k + 1 < segments.len(), "transfer at an end");
                prop_assert_eq!(segments[k - 1].kind, SegmentKind::Object { frame: from });
                prop_assert_eq!(segments[k + 1].kind, SegmentKind::Object { frame: to });
                for j in seg.first..=seg.last {
                    let s = &samples[j as usize];
                    // Strictly inside the band as measured, on the 2^-20 grid as
                    // stored: a band edge rounds onto 0 or 1.
                    if s.blend_frame != NO_FRAME {
                        prop_assert!(s.blend_d_norm >= 0.0 && s.blend_d_norm <= 1.0);
                    }
                }
                // The reach stays inside the neighbouring object segments (and, when
                // a neighbour is shared with another transfer, on this side of its
                // middle) and covers only samples outside the frame's core.
                let (before, after) = (segments[k - 1], segments[k + 1]);
                prop_assert!(seg.reach_first <= seg.first && seg.reach_first >= before.first);
                prop_assert!(seg.reach_last >= seg.last && seg.reach_last <= after.last);
                if k >= 2 {
                    prop_assert!(seg.reach_first > before.first + (before.last - before.first) / 2);
                }
                if k + 2 < segments.len() {
                    prop_assert!(seg.reach_last <= after.first + (after.last - after.first) / 2);
                }
                // Learning measures the demonstrated positions, the test the stored
                // ones (within the compact encoding's 6.61 um).
                let core = |frame: u8, j: u32| {
                    let f = &frames[frame as usize];
                    distance(samples[j as usize].sample.pose.position, f.pose.position)
                        >= f64::from(core_scale * f.radius) - 1e-5
                };
                for j in seg.reach_first..seg.first {
                    prop_assert!(core(from, j), "reach sample {} inside the core", j);
                }
                for j in seg.last + 1..=seg.reach_last {
                    prop_assert!(core(to, j), "reach sample {} inside the core", j);
                }
            }
        }
        if let SegmentKind::Object { .. } = seg.kind {
            prop_assert_eq!((seg.reach_first, seg.reach_last), (seg.first, seg.last));
        }
    }
    // The reference model: U (nearest frame, lowest index on ties, only within its
    // d_max) and W (transfer between different neighbours, else the neighbour).
    // Learning assigns the demonstrated sample, the model sees the stored one (on
    // the compact encoding's grid, within 6.61 um): a sample that close to its
    // d_max may fall on either side, and one that close to equidistant from two
    // frames may go to either, so every such choice is a model.
    const EDGE: f32 = 1e-5;
    let candidates: Vec<Vec<Option<u8>>> = samples
        .iter()
        .map(|s| {
            let d: Vec<f32> = frames
                .iter()
                .map(|f| Euclidean.distance(f, &s.sample))
                .collect();
            let best = d.iter().copied().fold(f32::INFINITY, f32::min);
            let mut out: Vec<Option<u8>> = Vec::new();
            for (i, (&di, f)) in d.iter().zip(frames).enumerate() {
                if di > best + EDGE {
                    continue;
                }
                if di < f.d_max + EDGE {
                    out.push(Some(i as u8));
                }
                if di >= f.d_max - EDGE {
                    out.push(None);
                }
            }
            out.dedup();
            if out.is_empty() {
                out.push(None);
            }
            out
        })
        .collect();
    let choices: u32 = candidates.iter().map(|c| c.len() as u32).product();
    prop_assume!(choices <= 64);
    let labels_of = |assigned: &[Option<u8>]| -> Vec<SegmentKind> {
        (0..n)
            .map(|j| match assigned[j] {
                Some(f) => SegmentKind::Object { frame: f },
                None => {
                    let p = assigned[..j].iter().rev().flatten().next().copied();
                    let s = assigned[j..].iter().flatten().next().copied();
                    match (p, s) {
                        (Some(p), Some(s)) if p != s => SegmentKind::Transfer { from: p, to: s },
                        (Some(f), _) | (None, Some(f)) => SegmentKind::Object { frame: f },
                        (None, None) => SegmentKind::Object { frame: 0 },
                    }
                }
            })
            .collect()
    };
    let got: Vec<SegmentKind> = samples
        .iter()
        .map(|s| segments[s.segment as usize].kind)
        .collect();
    let models = (0..choices).map(|choice| {
        let mut rest = choice;
        let assigned: Vec<Option<u8>> = candidates
            .iter()
            .map(|c| {
                let pick = c[rest as usize % c.len()];
                rest /= c.len() as u32;
                pick
            })
            .collect();
        labels_of(&assigned)
    });
    let mut first_model = None;
    for labels in models {
        if labels == got {
            return Ok(());
        }
        first_model.get_or_insert(labels);
    }
    let labels = first_model.unwrap_or_default();
    for (j, label) in labels.iter().enumerate() {
        prop_assert_eq!(got[j], *label, "sample {}", j);
    }
    Ok(())
}

fn check_finite(
    program: &Prog,
    start: &Pose,
    scene: &[teachonce_core::SceneObject],
    rate: f32,
    times: &[f32],
) -> Result<(), TestCaseError> {
    for config in all_configs() {
        let Ok(adapted) = adapt(program, start, scene, &config) else {
            continue; // a clean error is allowed
        };
        for (j, s) in reproduce(&adapted).iter().enumerate() {
            prop_assert!(pose_ok(&s.pose, 1e-4), "sample {} {:?} {:?}", j, s, config);
        }
        let len = adapted
            .resample_len(rate)
            .map_err(|e| TestCaseError::fail(format!("{e:?}")))?;
        let mut out = vec![blank(); len];
        adapted
            .resample_into(rate, &mut out)
            .map_err(|e| TestCaseError::fail(format!("{e:?}")))?;
        for s in &out {
            prop_assert!(pose_ok(&s.pose, 1e-4) && s.t.is_finite() && s.gripper.is_finite());
        }
        let mut cursor = Cursor::default();
        for t in times {
            let s = adapted
                .setpoint_at(&mut cursor, *t)
                .map_err(|e| TestCaseError::fail(format!("{e:?}")))?;
            prop_assert!(pose_ok(&s.pose, 1e-4), "stream at {} {:?}", t, s);
        }
    }
    Ok(())
}

fn blank() -> Setpoint {
    Setpoint {
        t: 0.0,
        pose: Pose::IDENTITY,
        gripper: 0.0,
        segment: 0,
    }
}

fn arb_case_and_scene(
) -> impl Strategy<Value = (DemoCase, (Pose, Vec<teachonce_core::SceneObject>))> {
    arb_demo_case(4).prop_flat_map(|case| {
        let scene = arb_scene(&case);
        (Just(case), scene)
    })
}

/// How well defined the turn of [`StartMapping::TurnWithNext`] is in this scene: the
/// length of its mix of the heading change (a unit vector) and the next frame's
/// twist (a vector of length 1 for a pure twist, 0 for a half turn about a
/// horizontal axis). Where it is near 0 (the two disagree by about half a turn,
/// with equal weights) the turn is undefined, and equivariance holds only up to
/// the rounding of that ill-conditioned direction; 0 without a next frame. 1 for
/// other mappings.
fn turn_conditioning(
    program: &Prog,
    start: &Pose,
    scene: &[teachonce_core::SceneObject],
    config: &AdaptConfig,
) -> f64 {
    let StartMapping::TurnWithNext { heading_share } = config.start else {
        return 1.0;
    };
    let next = program.segments().iter().find_map(|s| match s.kind {
        SegmentKind::Object { frame } if frame != 0 => Some(usize::from(frame)),
        SegmentKind::Transfer { to, .. } => Some(usize::from(to)),
        SegmentKind::Object { .. } => None,
    });
    // A task in free space only translates with the start: a turn of the whole
    // scene, which is only the start then, deliberately does not turn it.
    let Some(k) = next else { return 0.0 };
    let frames = program.frames();
    let Some(object) = scene.iter().find(|o| o.name == frames[k].name) else {
        return 1.0;
    };
    let flat = |p: [f32; 3], q: [f32; 3]| [f64::from(p[0] - q[0]), f64::from(p[1] - q[1])];
    let a = flat(frames[k].pose.position, frames[0].pose.position);
    let b = flat(object.pose.position, start.position);
    let (cos, sin) = (a[0] * b[0] + a[1] * b[1], a[0] * b[1] - a[1] * b[0]);
    let norm = cos.hypot(sin);
    if norm < 1e-6 {
        return 0.0;
    }
    let turn = teachonce_tests::uq(object.pose.orientation)
        * teachonce_tests::uq(frames[k].pose.orientation).inverse();
    let (w, u) = (turn.w, turn.k);
    let s = f64::from(heading_share);
    let x = s * cos / norm + (1.0 - s) * (w * w - u * u);
    let y = s * sin / norm + (1.0 - s) * 2.0 * w * u;
    x.hypot(y)
}

fn assert_equivariant(
    program: &Prog,
    g: &Rigid,
    start: &Pose,
    scene: &[teachonce_core::SceneObject],
    config: &AdaptConfig,
    filter: impl Fn(usize) -> bool,
) -> Result<(Vec<Setpoint>, Vec<Setpoint>), TestCaseError> {
    let moved_scene: Vec<_> = scene.iter().map(|o| g.apply_object(o)).collect();
    let a = adapt(program, start, scene, config)
        .map_err(|e| TestCaseError::fail(format!("adapt X: {e:?}")))?;
    let b = adapt(program, &g.apply(start), &moved_scene, config)
        .map_err(|e| TestCaseError::fail(format!("adapt GX: {e:?}")))?;
    let (a, b) = (reproduce(&a), reproduce(&b));
    for (j, (sa, sb)) in a.iter().zip(b.iter()).enumerate() {
        if !filter(j) {
            continue;
        }
        let ga = g.apply(&sa.pose);
        let dp = distance(ga.position, sb.pose.position);
        let dq = angle_between(ga.orientation, sb.pose.orientation);
        prop_assert!(
            dp < TOL_M,
            "sample {} position off by {} ({:?})",
            j,
            dp,
            config
        );
        prop_assert!(
            dq < TOL_RAD,
            "sample {} orientation off by {} ({:?}) stored {:?} seg {:?} G*a {:?} b {:?}",
            j,
            dq,
            config,
            program.samples()[j],
            program.segments()[program.samples()[j].segment as usize],
            ga,
            sb
        );
        prop_assert_eq!(sa.gripper.to_bits(), sb.gripper.to_bits());
    }
    Ok((a, b))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    /// Property 1: unchanged scene, unchanged output (paper's rule thresholds).
    #[test]
    fn identity_is_bit_exact(case in arb_demo_case(4)) {
        let program = learned(&case, &LearnConfig::default());
        prop_assert!(program.is_some(), "a well separated demo must learn");
        check_identity(program.as_deref().unwrap(), &case)?;
    }

    /// Property 1 for anything that learns: random objects, radii and overrides.
    #[test]
    fn identity_is_bit_exact_wild((case, config) in arb_wild_case()) {
        if let Some(program) = learned(&case, &config) {
            check_identity(&program, &case)?;
        }
    }

    /// Property 2: a rigid motion about the vertical (yaw + translation) of the whole
    /// new scene moves the adapted trajectory by the same motion, for both models,
    /// every blend shape and every start mapping (for `TurnWithNext`: where the task
    /// goes to an object and the turn is defined, see [`turn_conditioning`]).
    #[test]
    fn rigid_yaw_invariance(
        (case, (start, scene)) in arb_case_and_scene(),
        yaw in -3.1f64..3.1,
        t in prop::array::uniform3(-0.5f64..0.5),
    ) {
        let program = learned(&case, &LearnConfig::default()).unwrap();
        let g = Rigid::yaw(yaw, t);
        for config in all_configs() {
            if turn_conditioning(&program, &start, &scene, &config) < 0.1 {
                continue;
            }
            assert_equivariant(&program, &g, &start, &scene, &config, |_| true)?;
        }
    }

    /// Property 3: a tilt (rotation about a horizontal axis).
    ///
    /// What it means: the TwoFrame model only composes the frames' own rigid maps, so
    /// it is equivariant under every rigid motion, tilts included. The Stretch
    /// (paper) model builds each transfer frame with `z` as close to gravity-up as
    /// possible; gravity does not tilt with the scene, so the new transfer frame is
    /// `G * V * R_x(phi)`: it is rolled about its own x axis (the line between the
    /// two frames) by some `phi` against the tilted old one. Object segments still
    /// move exactly by `G`, but every transfer sample is rotated by `phi` about the
    /// transfer line: its orientation differs from `G * (adapted X)` by exactly
    /// `|phi|` and its position by `2 sin(|phi|/2)` times its distance from the line.
    /// The paper's transfers keep their "up" (e.g. an arc over an obstacle stays an
    /// arc upward) instead of tilting with the objects.
    #[test]
    fn tilt(
        (case, (start, scene)) in arb_case_and_scene(),
        axis_angle in 0.0f64..std::f64::consts::TAU,
        tilt in prop_oneof![-0.5f64..-0.1, 0.1f64..0.5],
        t in prop::array::uniform3(-0.5f64..0.5),
    ) {
        let program = learned(&case, &LearnConfig::default()).unwrap();
        let g = Rigid::about([axis_angle.cos(), axis_angle.sin(), 0.0], tilt, t);
        let on_object = |j: usize| {
            let seg = program.segments()[program.samples()[j].segment as usize];
            matches!(seg.kind, SegmentKind::Object { .. })
        };
        for config in all_configs() {
            if config.start != StartMapping::Rigid {
                // f_0's turn about gravity does not tilt with the scene either: the
                // samples an object's map alone gives still move by G exactly.
                let moved: Vec<_> = scene.iter().map(|o| g.apply_object(o)).collect();
                let own = adapt(&*program, &start, &scene, &config).unwrap();
                let tilted = adapt(&*program, &g.apply(&start), &moved, &config).unwrap();
                let by_object = |j: usize| {
                    let seg = program.segments()[program.samples()[j].segment as usize];
                    matches!(seg.kind, SegmentKind::Object { frame } if frame != 0)
                        && own.mapping(j) == Ok(Mapping::Object)
                        && tilted.mapping(j) == Ok(Mapping::Object)
                };
                assert_equivariant(&program, &g, &start, &scene, &config, by_object)?;
                continue;
            }
            match config.transfer {
                TransferModel::TwoFrame => {
                    assert_equivariant(&program, &g, &start, &scene, &config, |_| true)?;
                }
                // Stretch: object-segment samples move by G exactly.
                TransferModel::Stretch => {
                    assert_equivariant(&program, &g, &start, &scene, &config, on_object)?;
                }
            }
        }
        // Stretch, no blend: transfer samples are rolled by phi about the line.
        let config = AdaptConfig {
            transfer: TransferModel::Stretch,
            blend: BlendShape::Off,
            window: TransferWindow::Tight,
            start: StartMapping::Rigid,
        };
        let moved_scene: Vec<_> = scene.iter().map(|o| g.apply_object(o)).collect();
        let moved_start = g.apply(&start);
        let a = reproduce(&adapt(&program, &start, &scene, &config).unwrap());
        let b = reproduce(&adapt(&program, &moved_start, &moved_scene, &config).unwrap());
        let new_pose = |i: usize, start: &Pose, scene: &[teachonce_core::SceneObject]| -> Pose {
            if i == 0 {
                *start
            } else {
                let f = &program.frames()[i];
                scene.iter().find(|o| o.name == f.name).unwrap().pose
            }
        };
        let up = nalgebra::Vector3::<f32>::z();
        for seg in program.segments() {
            let SegmentKind::Transfer { from, to } = seg.kind else { continue };
            let (from, to) = (from as usize, to as usize);
            let (dp, ds) = (program.frames()[from].d_max, program.frames()[to].d_max);
            let frame = |start: &Pose, scene: &[teachonce_core::SceneObject]| {
                let p = new_pose(from, start, scene);
                let s = new_pose(to, start, scene);
                transfer_frame(&p.point(), dp, &s.point(), ds, &up, &p.try_rotation().unwrap())
                    .unwrap()
            };
            let vx = frame(&start, &scene);
            let vgx = frame(&moved_start, &moved_scene);
            // The new transfer frame's z is the unit vector closest to up: orthogonal to
            // x, in the plane of x and up, on up's side, so z.up = sqrt(1 - (x.up)^2).
            let rot: nalgebra::UnitQuaternion<f64> = nalgebra::convert(vgx.rotation);
            let up64 = nalgebra::Vector3::<f64>::z();
            let x = rot * nalgebra::Vector3::x();
            let z = rot * nalgebra::Vector3::z();
            prop_assert!(x.dot(&z).abs() < 1e-5);
            prop_assert!(x.cross(&up64).dot(&z).abs() < 1e-5);
            prop_assert!(
                (z.dot(&up64) - (1.0 - x.dot(&up64).powi(2)).sqrt()).abs() < 1e-4,
                "x {:?} z {:?}",
                x,
                z
            );
            // The roll phi between G * V'(X) and V'(GX).
            let gv = g.rotation * nalgebra::convert::<_, nalgebra::UnitQuaternion<f64>>(vx.rotation);
            let phi = gv.angle_to(&nalgebra::convert(vgx.rotation));
            for j in seg.first as usize..=seg.last as usize {
                let ga = g.apply(&a[j].pose);
                let dq = angle_between(ga.orientation, b[j].pose.orientation);
                prop_assert!((dq - phi).abs() < 1e-4, "sample {}: {} vs phi {}", j, dq, phi);
                // Distance of the sample from the transfer line in V'(GX).
                let rot: nalgebra::UnitQuaternion<f64> = nalgebra::convert(vgx.rotation);
                let origin: nalgebra::Vector3<f64> = nalgebra::convert(vgx.origin.coords);
                let local = rot.inverse() * (v64(b[j].pose.position) - origin);
                let off_line = (local.y * local.y + local.z * local.z).sqrt();
                let expected = 2.0 * (phi / 2.0).sin() * off_line;
                let dp = distance(ga.position, b[j].pose.position);
                prop_assert!((dp - expected).abs() < 1e-4, "sample {}: {} vs {}", j, dp, expected);
            }
        }
    }

    /// Property 4: every output of any finite scene is finite with unit quaternions,
    /// or adapt refuses the scene cleanly.
    #[test]
    fn outputs_are_finite(
        (case, (start, scene)) in arb_demo_case(4).prop_flat_map(|c| {
            let s = arb_degenerate_scene(&c);
            (Just(c), s)
        }),
        rate in 1.0f32..300.0,
        times in prop::collection::vec(-10.0f32..30.0, 0..20),
    ) {
        let program = learned(&case, &LearnConfig::default()).unwrap();
        check_finite(&program, &start, &scene, rate, &times)?;
    }

    /// Property 4 with wild demonstrations and thresholds.
    #[test]
    fn outputs_are_finite_wild(
        ((case, config), (start, scene)) in arb_wild_case().prop_flat_map(|(c, cfg)| {
            let s = arb_degenerate_scene(&c);
            (Just((c, cfg)), s)
        }),
        rate in 1.0f32..300.0,
        times in prop::collection::vec(-10.0f32..30.0, 0..20),
    ) {
        if let Some(program) = learned(&case, &config) {
            check_finite(&program, &start, &scene, rate, &times)?;
        }
    }

    /// Property 5: the segments tile the samples and follow U and W.
    #[test]
    fn segments_tile(case in arb_demo_case(6)) {
        let program = learned(&case, &LearnConfig::default()).unwrap();
        check_segments(&program, 1.0)?;
    }

    /// Property 5 for anything that learns.
    #[test]
    fn segments_tile_wild((case, config) in arb_wild_case()) {
        if let Some(program) = learned(&case, &config) {
            check_segments(&program, config.core_scale)?;
        }
    }

    /// Property 6: the batch resampling is the stream, bit for bit, and the stream at
    /// arbitrary (non-monotone) times does not depend on the cursor's history.
    #[test]
    fn stream_equals_batch(
        (case, (start, scene)) in arb_case_and_scene(),
        rate in 1.0f32..400.0,
        times in prop::collection::vec(-1.0f64..1.0, 1..60),
        config_index in 0usize..64,
    ) {
        let program = learned(&case, &LearnConfig::default()).unwrap();
        let configs = all_configs();
        let config = configs[config_index % configs.len()];
        let adapted = adapt(&program, &start, &scene, &config).unwrap();
        let len = adapted.resample_len(rate).unwrap();
        let mut batch = vec![blank(); len + 3];
        prop_assert_eq!(adapted.resample_into(rate, &mut batch).unwrap(), len);
        let t0 = program.samples()[0].sample.t;
        let mut cursor = Cursor::default();
        let t_end = program.samples().last().unwrap().sample.t;
        for (k, b) in batch.iter().take(len).enumerate() {
            // The grid, and the last sample's own time at the end.
            let t = if k + 1 == len { t_end } else { grid_time(t0, program.duration(), rate, k) };
            prop_assert_eq!(b.t.to_bits(), t.to_bits(), "tick {} time", k);
            let s = adapted.setpoint_at(&mut cursor, t).unwrap();
            prop_assert_eq!(setpoint_bits(&s), setpoint_bits(b), "tick {}", k);
            if k > 0 {
                prop_assert!(b.t >= batch[k - 1].t);
            }
        }
        let last = adapted.sample(adapted.len() - 1).unwrap();
        prop_assert_eq!(setpoint_bits(&batch[len - 1]), setpoint_bits(&last));
        // Random times in and around the demonstration, in random order, plus the
        // sample times themselves.
        let span = f64::from(t_end - t0);
        let mut cursor = Cursor::default();
        let mut all: Vec<f32> = times
            .iter()
            .map(|u| (f64::from(t0) + span * (0.5 + 0.6 * u)) as f32)
            .collect();
        all.extend(program.samples().iter().rev().step_by(7).map(|s| s.sample.t));
        for t in all {
            let s = adapted.setpoint_at(&mut cursor, t).unwrap();
            let fresh = adapted.setpoint_at(&mut Cursor::default(), t).unwrap();
            prop_assert_eq!(setpoint_bits(&s), setpoint_bits(&fresh), "t = {}", t);
        }
    }
}
