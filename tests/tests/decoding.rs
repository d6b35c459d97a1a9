//! Property 7: decoding programs from untrusted bytes never panics, and a decoded
//! program that validates can be adapted and sampled without panic.
// Index loops over sample ranges read closer to the paper's notation.
#![allow(clippy::needless_range_loop)]

use proptest::prelude::*;
use teachonce_core::{
    adapt, learn, AdaptConfig, BlendShape, Cursor, LearnConfig, Pose, SceneObject, Setpoint,
    StartMapping, TransferModel, TransferWindow,
};
use teachonce_tests::{arb_demo_case, arb_quat, boxed, q32, SmallProg};

/// Exercises everything a device would do with a decoded program; must not panic.
/// Returns whether `validate` accepted it.
fn exercise(program: &SmallProg, scene_shift: [f32; 3], q: [f32; 4]) -> bool {
    let valid = program.validate().is_ok();
    let frames = program.frames();
    let Some(first) = frames.first() else {
        return valid;
    };
    // The program's own scene, and a moved one.
    let own: Vec<SceneObject> = frames
        .iter()
        .skip(1)
        .map(|f| SceneObject {
            name: f.name.clone(),
            kind: f.kind.clone(),
            pose: f.pose,
            radius: f.radius,
            d_max: None,
            d_blend: None,
        })
        .collect();
    let moved: Vec<SceneObject> = own
        .iter()
        .map(|o| {
            let mut o = o.clone();
            for (p, d) in o.pose.position.iter_mut().zip(scene_shift) {
                *p += d;
            }
            o.pose.orientation = q;
            o
        })
        .collect();
    let moved_start = Pose {
        position: [0.1, 0.2, 0.3],
        orientation: q,
    };
    let configs = [
        AdaptConfig::default(),
        AdaptConfig::PAPER,
        AdaptConfig {
            transfer: TransferModel::TwoFrame,
            blend: BlendShape::NormalisedSigmoid,
            window: TransferWindow::SpeedBounded { speed_ratio: 1.5 },
            start: StartMapping::Rigid,
        },
        AdaptConfig {
            transfer: TransferModel::TwoFrame,
            blend: BlendShape::PaperSigmoid,
            window: TransferWindow::Tight,
            start: StartMapping::TurnWithNext { heading_share: 1.0 },
        },
    ];
    for (start, scene) in [(&first.pose, &own), (&moved_start, &moved)] {
        for config in &configs {
            let Ok(adapted) = adapt(program, start, scene, config) else {
                continue;
            };
            let _ = adapted.report();
            for j in 0..adapted.len() + 1 {
                let _ = adapted.sample(j);
            }
            let mut out = vec![
                Setpoint {
                    t: 0.0,
                    pose: Pose::IDENTITY,
                    gripper: 0.0,
                    segment: 0,
                };
                adapted.len()
            ];
            let _ = adapted.reproduce_into(&mut out);
            for rate in [0.5f32, 50.0] {
                if let Ok(len) = adapted.resample_len(rate) {
                    if len <= 20_000 {
                        let mut out = vec![
                            out.first().copied().unwrap_or(Setpoint {
                                t: 0.0,
                                pose: Pose::IDENTITY,
                                gripper: 0.0,
                                segment: 0,
                            });
                            len
                        ];
                        let _ = adapted.resample_into(rate, &mut out);
                    }
                }
            }
            let mut cursor = Cursor::default();
            let t0 = program.samples().first().map_or(0.0, |s| s.sample.t);
            let d = program.duration();
            for t in [
                t0 - 1.0,
                t0,
                t0 + 0.3 * d,
                t0 + 0.1 * d,
                t0 + d,
                t0 + 2.0 * d,
                f32::NAN,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::MAX,
            ] {
                let _ = adapted.setpoint_at(&mut cursor, t);
                let _ = adapted.setpoint_at(&mut Cursor::default(), t);
            }
        }
    }
    valid
}

/// Float bit patterns that tend to break arithmetic.
const NASTY: [u32; 12] = [
    0x7FC0_0000, // NaN
    0x7F80_0000, // +inf
    0xFF80_0000, // -inf
    0x8000_0000, // -0
    0x0000_0001, // smallest subnormal
    0x7F7F_FFFF, // f32::MAX
    0xFF7F_FFFF, // f32::MIN
    0x3F80_0000, // 1.0
    0xBF80_0000, // -1.0
    0x0080_0000, // smallest normal
    0x6C4E_6B28, // ~1e27
    0x4B18_9680, // 1e7
];

#[derive(Clone, Debug)]
enum Mutation {
    Flip { at: usize, xor: u8 },
    Float { at: usize, which: usize },
    Byte { at: usize, value: u8 },
    Truncate { len: usize },
}

fn arb_mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (any::<usize>(), 1u8..=255).prop_map(|(at, xor)| Mutation::Flip { at, xor }),
        3 => (any::<usize>(), 0usize..NASTY.len()).prop_map(|(at, which)| Mutation::Float { at, which }),
        2 => (any::<usize>(), any::<u8>()).prop_map(|(at, value)| Mutation::Byte { at, value }),
        1 => any::<usize>().prop_map(|len| Mutation::Truncate { len }),
    ]
}

fn mutate(bytes: &mut Vec<u8>, mutations: &[Mutation]) {
    for m in mutations {
        if bytes.is_empty() {
            return;
        }
        let n = bytes.len();
        match *m {
            Mutation::Flip { at, xor } => bytes[at % n] ^= xor,
            Mutation::Byte { at, value } => bytes[at % n] = value,
            Mutation::Float { at, which } => {
                let at = at % n;
                for (k, b) in NASTY[which].to_le_bytes().iter().enumerate() {
                    if let Some(slot) = bytes.get_mut(at + k) {
                        *slot = *b;
                    }
                }
            }
            Mutation::Truncate { len } => bytes.truncate(len % (n + 1)),
        }
    }
}

fn encoded_program() -> impl Strategy<Value = Vec<u8>> {
    arb_demo_case(3).prop_filter_map("learns into a small program", |case| {
        let demo: Vec<_> = case.demo.iter().take(64).copied().collect();
        let mut program = boxed::<64, 4, 16>();
        learn(&demo, &case.objects, &LearnConfig::default(), &mut program).ok()?;
        postcard::to_allocvec(&*program).ok()
    })
}

/// `Program::decode_in_place` (the controller's decoder, no stack temporary) accepts
/// exactly what postcard accepts, with the same result (compared re-encoded, so that
/// NaNs compare equal) and the same length used.
fn decodes_like_postcard(bytes: &[u8]) -> Result<(), TestCaseError> {
    let mut in_place = boxed::<64, 4, 16>();
    let ours = in_place.decode_in_place(bytes);
    match postcard::take_from_bytes::<SmallProg>(bytes) {
        Ok((theirs, rest)) => {
            prop_assert_eq!(ours, Ok(bytes.len() - rest.len()));
            prop_assert_eq!(
                postcard::to_allocvec(&*in_place).unwrap(),
                postcard::to_allocvec(&theirs).unwrap()
            );
        }
        Err(_) => {
            prop_assert!(
                ours.is_err(),
                "postcard refused, decode_in_place took {ours:?}"
            );
            prop_assert!(in_place.samples().is_empty() && in_place.frames().is_empty());
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(10_000))]

    /// Arbitrary bytes.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2000)) {
        decodes_like_postcard(&bytes)?;
        if let Ok(program) = postcard::from_bytes::<SmallProg>(&bytes) {
            exercise(&program, [0.1, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]);
        }
    }

    /// Valid encodings with random flips, nasty floats and truncations; also the
    /// unmutated encoding must round-trip and validate.
    #[test]
    fn mutated_encodings_never_panic(
        bytes in encoded_program(),
        mutations in prop::collection::vec(arb_mutation(), 0..6),
        shift in prop::array::uniform3(-0.5f32..0.5),
        q in arb_quat(),
    ) {
        let original = postcard::from_bytes::<SmallProg>(&bytes).unwrap();
        prop_assert_eq!(original.validate(), Ok(()));
        prop_assert_eq!(postcard::to_allocvec(&original).unwrap(), bytes.clone());
        let mut bytes = bytes;
        decodes_like_postcard(&bytes)?;
        mutate(&mut bytes, &mutations);
        decodes_like_postcard(&bytes)?;
        if let Ok(program) = postcard::from_bytes::<SmallProg>(&bytes) {
            exercise(&program, shift, q32(&q));
        }
    }
}

/// `Program::decode_compact` on any bytes: no panic; a refusal leaves the program
/// empty; what it accepts re-encodes to the bytes it used when it validates (the
/// encoding is the only one of its program).
fn decodes_compact_safely(bytes: &[u8]) -> Result<(), TestCaseError> {
    let mut program = boxed::<64, 4, 16>();
    match program.decode_compact(bytes) {
        Ok(used) => {
            prop_assert!(used <= bytes.len());
            if program.validate().is_ok() {
                if let Ok(len) = program.compact_len() {
                    let mut again = vec![0; len];
                    prop_assert_eq!(program.encode_compact(&mut again), Ok(len));
                    let mut back = boxed::<64, 4, 16>();
                    prop_assert_eq!(back.decode_compact(&again), Ok(len));
                    prop_assert_eq!(
                        postcard::to_allocvec(&*back).unwrap(),
                        postcard::to_allocvec(&*program).unwrap()
                    );
                }
            }
            exercise(&program, [0.1, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]);
        }
        Err(_) => {
            prop_assert!(program.samples().is_empty() && program.frames().is_empty());
        }
    }
    Ok(())
}

fn compact_program() -> impl Strategy<Value = Vec<u8>> {
    arb_demo_case(3).prop_filter_map("learns into a small program", |case| {
        let demo: Vec<_> = case.demo.iter().take(64).copied().collect();
        let mut program = boxed::<64, 4, 16>();
        learn(&demo, &case.objects, &LearnConfig::default(), &mut program).ok()?;
        let mut bytes = vec![0; program.compact_len().ok()?];
        program.encode_compact(&mut bytes).ok()?;
        Some(bytes)
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(10_000))]

    /// Arbitrary bytes into the compact decoder.
    #[test]
    fn arbitrary_bytes_never_panic_the_compact_decoder(
        bytes in prop::collection::vec(any::<u8>(), 0..2000),
    ) {
        decodes_compact_safely(&bytes)?;
    }

    /// Compact encodings of learned programs with random flips, nasty floats and
    /// truncations; the unmutated one decodes to a valid program.
    #[test]
    fn mutated_compact_encodings_never_panic(
        bytes in compact_program(),
        mutations in prop::collection::vec(arb_mutation(), 0..6),
    ) {
        let mut program = boxed::<64, 4, 16>();
        prop_assert_eq!(program.decode_compact(&bytes), Ok(bytes.len()));
        prop_assert_eq!(program.validate(), Ok(()));
        let mut bytes = bytes;
        mutate(&mut bytes, &mutations);
        decodes_compact_safely(&bytes)?;
    }
}
