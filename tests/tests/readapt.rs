//! Incremental re-adaptation (`Adaptation::update`): reusing the maps of frames that
//! did not move and of segments already executed gives, from the given segment on,
//! exactly what a fresh `adapt` to the new scene gives.

use proptest::prelude::*;
use teachonce_core::{
    adapt, learn, AdaptConfig, BlendShape, Cursor, LearnConfig, Pose, SceneObject, StartMapping,
    TransferModel, TransferWindow,
};
use teachonce_tests::{arb_demo_case, arb_scene, boxed, setpoint_bits, DemoCase, Prog};

fn configs() -> [AdaptConfig; 4] {
    [
        AdaptConfig::default(),
        AdaptConfig::PAPER,
        AdaptConfig {
            transfer: TransferModel::TwoFrame,
            blend: BlendShape::NormalisedSigmoid,
            window: TransferWindow::SpeedBounded { speed_ratio: 2.0 },
            start: StartMapping::TurnWithNext { heading_share: 1.0 },
        },
        AdaptConfig {
            transfer: TransferModel::Stretch,
            blend: BlendShape::Off,
            window: TransferWindow::Tight,
            start: StartMapping::Rigid,
        },
    ]
}

fn learned(case: &DemoCase) -> Option<Box<Prog>> {
    let mut program = boxed::<512, 8, 64>();
    learn(
        &case.demo,
        &case.objects,
        &LearnConfig::default(),
        &mut program,
    )
    .ok()?;
    Some(program)
}

type Scene = (Pose, Vec<SceneObject>);

fn arb_two_scenes() -> impl Strategy<Value = (DemoCase, Scene, Scene, f64, usize)> {
    arb_demo_case(4).prop_flat_map(|case| {
        let (x, y) = (arb_scene(&case), arb_scene(&case));
        (Just(case), x, y, 0.0..1.0f64, 0..4usize)
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    /// Adapt to X, update to Y from segment k: every sample of segment k on equals
    /// a fresh adaptation to Y, bit for bit.
    #[test]
    fn update_equals_a_fresh_adaptation_from_its_segment_on(
        (case, (start_x, scene_x), (start_y, scene_y), at, which) in arb_two_scenes()
    ) {
        let Some(program) = learned(&case) else { return Ok(()) };
        let config = configs()[which];
        let Ok(fresh_x) = adapt(&*program, &start_x, &scene_x, &config) else { return Ok(()) };
        let before: Vec<_> = (0..program.samples().len())
            .map(|j| fresh_x.sample(j).map(|s| setpoint_bits(&s)))
            .collect();
        let mut adaptation = fresh_x.into_adaptation();
        let k = ((at * program.segments().len() as f64) as usize).min(program.segments().len() - 1);
        let updated = adaptation.update(&*program, &start_y, &scene_y, k);
        let Ok(fresh_y) = adapt(&*program, &start_y, &scene_y, &config) else { return Ok(()) };
        prop_assert!(updated.is_ok(), "update refused what adapt took: {updated:?}");
        for (j, stored) in program.samples().iter().enumerate() {
            let ours = adaptation.sample(&*program, j).map(|s| setpoint_bits(&s));
            if usize::from(stored.segment) >= k {
                prop_assert_eq!(ours, fresh_y.sample(j).map(|s| setpoint_bits(&s)), "sample {} (segment {}, from {})", j, stored.segment, k);
            } else {
                // Executed segments are not rebuilt; what they would give now is not
                // specified, but it is still a value, never a panic.
                prop_assert!(ours.is_ok() && before[j].is_ok());
            }
        }
    }

    /// An update to the same scene changes nothing; an update from segment 0 is a
    /// fresh adaptation, report included.
    #[test]
    fn same_scene_update_is_a_no_op_and_from_zero_is_fresh(
        (case, (start_x, scene_x), (start_y, scene_y), _at, which) in arb_two_scenes()
    ) {
        let Some(program) = learned(&case) else { return Ok(()) };
        let config = configs()[which];
        let Ok(fresh_x) = adapt(&*program, &start_x, &scene_x, &config) else { return Ok(()) };
        let report_x = fresh_x.report();
        let bits = |a: &teachonce_core::Adaptation<8, 64>| -> Vec<_> {
            (0..program.samples().len()).map(|j| a.sample(&*program, j).map(|s| setpoint_bits(&s))).collect()
        };
        let mut adaptation = fresh_x.into_adaptation();
        let before = bits(&adaptation);
        prop_assert_eq!(adaptation.update(&*program, &start_x, &scene_x, 0), Ok(report_x));
        prop_assert_eq!(bits(&adaptation), before);
        if let Ok(fresh_y) = adapt(&*program, &start_y, &scene_y, &config) {
            prop_assert_eq!(adaptation.update(&*program, &start_y, &scene_y, 0), Ok(fresh_y.report()));
            let y = fresh_y.into_adaptation();
            prop_assert_eq!(bits(&adaptation), bits(&y));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// A cursor streams at several ticks per sample interval (holding the samples
    /// around it) through an in-place update and alternately over two adaptations:
    /// every setpoint is, bit for bit, the one a fresh cursor gives at that time.
    #[test]
    fn a_cursor_streams_through_an_update_as_a_fresh_one(
        (case, (start_x, scene_x), (start_y, scene_y), at, which) in arb_two_scenes(),
        ticks_per_sample in 1usize..12,
    ) {
        let Some(program) = learned(&case) else { return Ok(()) };
        let config = configs()[which];
        let Ok(fresh_x) = adapt(&*program, &start_x, &scene_x, &config) else { return Ok(()) };
        let Ok(other) = adapt(&*program, &start_y, &scene_y, &config) else { return Ok(()) };
        let mut adaptation = fresh_x.into_adaptation();
        let other = other.into_adaptation();
        let samples = program.samples();
        let (t0, t_end) = (samples[0].sample.t, samples[samples.len() - 1].sample.t);
        let ticks = samples.len() * ticks_per_sample;
        let time = |k: usize| t0 + (t_end - t0) * k as f32 / ticks as f32;
        let switch = (at * ticks as f64) as usize;
        let (mut cursor, mut beside) = (Cursor::default(), Cursor::default());
        for k in 0..=ticks {
            if k == switch {
                prop_assert!(adaptation.update(&*program, &start_y, &scene_y, 0).is_ok());
            }
            let t = time(k);
            for (a, cursor) in [(&adaptation, &mut cursor), (&other, &mut beside)] {
                let streamed = a.setpoint_at(&*program, cursor, t).map(|s| setpoint_bits(&s));
                let fresh = a.setpoint_at(&*program, &mut Cursor::default(), t).map(|s| setpoint_bits(&s));
                prop_assert_eq!(streamed, fresh, "tick {} (update at {})", k, switch);
            }
            // One cursor over both adaptations in turn.
            let a = if k % 2 == 0 { &adaptation } else { &other };
            let shared = a.setpoint_at(&*program, &mut beside.clone(), t).map(|s| setpoint_bits(&s));
            prop_assert_eq!(shared, a.setpoint_at(&*program, &mut Cursor::default(), t).map(|s| setpoint_bits(&s)));
        }
    }
}

/// A failed update leaves the adaptation unusable, and the next good one repairs it.
#[test]
fn failed_update_is_refused_then_repaired() {
    let case = DemoCase {
        demo: (0..40)
            .map(|j| {
                let s = j as f32 / 39.0;
                teachonce_tests::sample(
                    j as f32 * 0.02,
                    [0.3 + 0.3 * s, 0.0, 0.4 - 0.35 * s],
                    teachonce_tests::Q_DOWN,
                    0.0,
                )
            })
            .collect(),
        objects: vec![teachonce_tests::object(
            "cup",
            "cup",
            [0.6, 0.0, 0.05],
            teachonce_tests::Q_IDENTITY,
            0.03,
        )],
    };
    let program = learned(&case).expect("learns");
    let start = case.start();
    let adapted = adapt(&*program, &start, &case.objects, &AdaptConfig::default()).expect("adapts");
    let mut adaptation = adapted.into_adaptation();
    // A cursor holding two samples of the good adaptation does not give them after.
    let mid = program.samples()[20].sample.t + 0.001;
    let mut cursor = Cursor::default();
    assert!(adaptation.setpoint_at(&*program, &mut cursor, mid).is_ok());
    let mut wrong = case.objects.clone();
    wrong[0].kind = teachonce_tests::name("plate");
    assert_eq!(
        adaptation.update(&*program, &start, &wrong, 0),
        Err(teachonce_core::Error::UnknownObjectKind { object: 0 })
    );
    assert_eq!(
        adaptation.sample(&*program, 0),
        Err(teachonce_core::Error::CorruptProgram { at: 0 })
    );
    assert_eq!(
        adaptation.setpoint_at(&*program, &mut cursor, mid),
        Err(teachonce_core::Error::CorruptProgram { at: 0 })
    );
    let mut moved = case.objects.clone();
    moved[0].pose.position[1] = 0.1;
    assert!(adaptation.update(&*program, &start, &moved, 0).is_ok());
    let fresh = adapt(&*program, &start, &moved, &AdaptConfig::default()).expect("adapts");
    for j in 0..program.samples().len() {
        assert_eq!(adaptation.sample(&*program, j), fresh.sample(j));
    }
}
