//! The compact program encoding: lossless on every learned (quantised) program,
//! within the stated error bound of the demonstration, and its quantiser within the
//! bound on arbitrary samples (thousands of random cases each).

use proptest::prelude::*;
use teachonce_core::method::compact::{
    quantise_sample, GRIPPER_ERROR, ORIENTATION_ERROR, POSITION_ERROR, TIME_ERROR,
};
use teachonce_core::{learn, DemoSample, LearnConfig, Program};
use teachonce_tests::{
    angle_between, arb_demo_case, arb_quat, arb_wild_case, boxed, q32, v64, Prog,
};

/// The sample `quantised` is within the stated bounds of `original`.
fn within_bound(original: &DemoSample, quantised: &DemoSample) -> Result<(), TestCaseError> {
    let dp = (v64(original.pose.position) - v64(quantised.pose.position)).norm();
    prop_assert!(dp <= f64::from(POSITION_ERROR), "position off by {dp}");
    let da = angle_between(original.pose.orientation, quantised.pose.orientation);
    prop_assert!(
        da <= f64::from(ORIENTATION_ERROR),
        "orientation off by {da}"
    );
    let dt = (f64::from(original.t) - f64::from(quantised.t)).abs();
    prop_assert!(dt <= f64::from(TIME_ERROR), "time off by {dt}");
    let dg = (f64::from(original.gripper) - f64::from(quantised.gripper)).abs();
    prop_assert!(dg <= f64::from(GRIPPER_ERROR), "gripper off by {dg}");
    Ok(())
}

/// Encodes, decodes and compares bit for bit (postcard bytes, so that `-0.0` and
/// `0.0` differ); the decoded program validates and `compact_len` is the length.
fn round_trips<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
) -> Result<usize, TestCaseError> {
    let len = program
        .compact_len()
        .map_err(|e| TestCaseError::fail(format!("compact_len: {e:?}")))?;
    let mut bytes = vec![0u8; len];
    prop_assert_eq!(program.encode_compact(&mut bytes), Ok(len));
    if len > 0 {
        prop_assert_eq!(
            program.encode_compact(&mut bytes[..len - 1]),
            Err(teachonce_core::Error::OutputTooSmall { needed: len })
        );
    }
    let mut decoded = boxed::<N, M, S>();
    prop_assert_eq!(decoded.decode_compact(&bytes), Ok(len));
    prop_assert_eq!(decoded.validate(), Ok(()));
    prop_assert_eq!(
        postcard::to_allocvec(&*decoded).unwrap(),
        postcard::to_allocvec(program).unwrap()
    );
    Ok(len)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    /// Learned programs: decode(encode(p)) == p, and every stored sample within
    /// the bound of its demonstrated sample.
    #[test]
    fn learned_programs_round_trip_within_the_bound(case in arb_demo_case(4)) {
        let mut program = boxed::<512, 8, 64>();
        learn(&case.demo, &case.objects, &LearnConfig::default(), &mut program).unwrap();
        round_trips::<512, 8, 64>(&program)?;
        for (stored, original) in program.samples().iter().zip(&case.demo) {
            within_bound(original, &stored.sample)?;
        }
    }

    /// Wild scenes and settings (overlapping hulls, empty bands, many transfers).
    #[test]
    fn wild_programs_round_trip((case, config) in arb_wild_case()) {
        let mut program: Box<Prog> = boxed();
        if learn(&case.demo, &case.objects, &config, &mut program).is_ok() {
            round_trips::<512, 8, 64>(&program)?;
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    /// The quantiser on arbitrary samples: within the bound, idempotent for time,
    /// position and gripper, orientations of every kind
    /// (near `w = 0`, near ties of the largest components, not quite unit).
    #[test]
    fn quantised_samples_are_within_the_bound(
        t in -1e5f32..1e5,
        position in prop::array::uniform3(-1e4f32..1e4),
        q in arb_quat(),
        axis_tie in prop::sample::select(vec![None, Some(0usize), Some(1), Some(2)]),
        stretch in 0.9995f32..1.0005,
        gripper in -1.0f32..1.0,
    ) {
        let mut orientation = q32(&q);
        if let Some(i) = axis_tie {
            // Two components of (nearly) the same magnitude.
            orientation[i + 1] = orientation[0] * (1.0 + 1e-7);
        }
        let orientation = orientation.map(|c| c * stretch);
        let original = DemoSample {
            t,
            pose: teachonce_core::Pose { position, orientation },
            gripper,
        };
        let quantised = quantise_sample(&original, 7).unwrap();
        within_bound(&original, &quantised)?;
        prop_assert_eq!(quantised.pose.check(), Ok(()));
        let again = quantise_sample(&quantised, 7).unwrap();
        prop_assert_eq!(again.t.to_bits(), quantised.t.to_bits());
        prop_assert_eq!(again.pose.position.map(f32::to_bits), quantised.pose.position.map(f32::to_bits));
        prop_assert_eq!(again.gripper.to_bits(), quantised.gripper.to_bits());
        // The orientation's form may change at a tie, still within the bound.
        within_bound(&quantised, &again)?;
    }
}

/// Bytes per stored sample of a typical demonstration (100 Hz, a smooth reach and
/// place with the gripper closing): at most 20, as the budget asks.
#[test]
fn a_smooth_demonstration_takes_under_20_bytes_per_sample() {
    let demo: Vec<DemoSample> = (0..2000)
        .map(|j| {
            let s = j as f32 / 1999.0;
            let angle = 1.5 * s;
            DemoSample {
                t: j as f32 * 0.01,
                pose: teachonce_core::Pose {
                    position: [0.3 + 0.3 * s, 0.2 * (6.0 * s).sin(), 0.4 - 0.35 * s],
                    orientation: [0.0, (angle / 2.0).cos(), (angle / 2.0).sin(), 0.0],
                },
                gripper: if s < 0.5 { 0.08 } else { 0.02 },
            }
        })
        .collect();
    let mut program = boxed::<2000, 2, 8>();
    learn(&demo, &[], &LearnConfig::default(), &mut program).unwrap();
    let len = program.compact_len().unwrap();
    let per_sample = len as f64 / demo.len() as f64;
    assert!(per_sample <= 20.0, "{per_sample} bytes per sample");
    let postcard = postcard::to_allocvec(&*program).unwrap().len() as f64 / demo.len() as f64;
    println!("compact {per_sample:.2} bytes per sample, postcard {postcard:.2}");
    assert!(per_sample < postcard / 2.0);
}
