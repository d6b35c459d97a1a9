//! The compact program encoding: the stored samples on fixed power-of-two grids,
//! delta-coded as zigzag varints, the frames and segments as postcard writes them.
//!
//! Learning stores every sample snapped to the grids (as [`quantise_sample`] does,
//! bit for bit; [`Program::quantise`] snaps a whole program, e.g. one read from an old
//! file): from then on the program holds exactly what the encoding can carry, so
//! `Program::encode_compact` and `Program::decode_compact` (feature `link`) are lossless (the
//! same bits back) on the host and on every device alike, and the identity property
//! (the program's own scene reproduces it bit for bit) holds on the decoded program.
//!
//! Grids, and the error bound of a quantised sample against the sample learning got
//! (the conditioned demonstration):
//!
//! | value | grid | bound |
//! |---|---|---|
//! | position (m) | 2^-17 (7.63 um) per axis | [`POSITION_ERROR`] (Euclidean) |
//! | orientation | 2^-19 on three quaternion components | [`ORIENTATION_ERROR`] (rotation angle) |
//! | time (s) | 2^-20 | [`TIME_ERROR`] |
//! | gripper (m) | 2^-20 | [`GRIPPER_ERROR`] |
//! | blend band position | 2^-20 | [`BLEND_ERROR`] |
//!
//! A grid value is `k * 2^-e` with the integer `k = round(x * 2^e)`: both products
//! are exact in `f32` (powers of two), and a value whose `f32` spacing is already
//! coarser than the grid is its own grid value, so snapping never needs `f64`.
//!
//! The orientation keeps its three smallest components of the normalised quaternion
//! on the grid and recomputes the largest (at least 1/2 in magnitude, so well
//! conditioned) as `±sqrt(1 - a² - b² - c²)`, its sign kept: the quaternion's sign
//! is the program's, not canonicalised.
//!
//! Bytes (`encode_compact`):
//!
//! ```text
//! postcard  frames, segments, has_gripper, up, demo_motion (as in the postcard program)
//! varint    sample count n
//! n times   tag byte: bits 0-1 index of the recomputed quaternion component (w, x, y, z),
//!                     bit 2 its sign is negative, bit 3 the sample has a blend band,
//!                     bit 4 a blend frame byte follows (the band's frame changed)
//!           [u8 blend frame]
//!           zigzag varints, each the grid integer minus its prediction:
//!           t, x, y, z, the three kept quaternion components (predicted linearly from
//!           the two previous samples), gripper (predicted as the previous one),
//!           [blend band position, linearly from the two previous samples that had one]
//! ```
//!
//! A sample's segment index is not sent: it follows from the segments.

use nalgebra::UnitQuaternion;

use crate::math;
use crate::method::pose::{self, Pose, PoseFault};
use crate::method::program::{DemoSample, Program};
use crate::Error;

/// Bound on the Euclidean position error of a quantised sample, metres:
/// `sqrt(3) * 2^-18` (half a grid step per axis).
pub const POSITION_ERROR: f32 = 6.61e-6;
/// Bound on the rotation angle between a sample's (normalised) orientation and its
/// quantised one, radians: three components within `2^-20` each move the recomputed
/// one by at most `sqrt 3` times as much (it is at least 1/2), so the quaternion by
/// at most `3.31e-6`, and the angle `2 asin` of that; `f32` rounding of the
/// recomputation is below `1e-7`.
pub const ORIENTATION_ERROR: f32 = 6.7e-6;
/// Bound on the time error of a quantised sample, seconds (`2^-21`).
pub const TIME_ERROR: f32 = 4.77e-7;
/// Bound on the gripper error of a quantised sample, metres (`2^-21`).
pub const GRIPPER_ERROR: f32 = 4.77e-7;
/// Bound on the error of a transfer sample's blend band position (`2^-21`, of a
/// value in `[0, 1]`).
pub const BLEND_ERROR: f32 = 4.77e-7;

/// A power-of-two grid `k * 2^-e`.
#[derive(Clone, Copy)]
struct Grid {
    /// `2^e`.
    scale: f32,
    /// `2^-e`.
    step: f32,
}

/// `2^e` for `e` in `0..=126`, exactly (the `f32` of that exponent field).
const fn power_of_two(e: u32) -> f32 {
    f32::from_bits((127 + e) << 23)
}

const fn grid(e: u32) -> Grid {
    Grid {
        scale: power_of_two(e),
        step: f32::from_bits((127 - e) << 23),
    }
}

const POSITION: Grid = grid(17);
const ORIENTATION: Grid = grid(19);
const TIME: Grid = grid(20);
const GRIPPER: Grid = grid(20);
const BLEND: Grid = grid(20);

/// Grid integers beyond this magnitude are refused (times beyond 2^20 s = 12 days,
/// grippers beyond 1 km); every difference of two of them fits an `i64`.
const MAX_UNITS: f32 = power_of_two(40);

/// Added to and subtracted from a value below 2^22 in magnitude, whatever its sign,
/// brings it where the `f32` spacing is 1 and back: rounded to an integer, ties to
/// even (`1.5 * 2^23`).
const EITHER_SIGN: f32 = 12_582_912.0;
/// From here on (2^23) every `f32` is an integer; below it and from 2^22, adding and
/// subtracting it with the value's sign rounds.
const SPACING_ONE: f32 = 8_388_608.0;

/// `y` rounded to an integer (ties to even) for `|y| < 2^22`: the same bits on every
/// target and two instructions where `roundf` is a function call. Never `-0.0`
/// (`x - x` is `+0.0`).
#[inline(always)]
fn round_small(y: f32) -> f32 {
    (y + EITHER_SIGN) - EITHER_SIGN
}

impl Grid {
    /// The grid integer nearest `x` as an `f32` (`+0.0` for zero, as the integer
    /// round trip of decoding gives), if `x` is finite and within [`MAX_UNITS`].
    /// One range test in the common case: a value rounded below 2^22 is within.
    #[inline(always)]
    fn round_units(self, x: f32) -> Option<f32> {
        let y = x * self.scale;
        let magnitude = y.abs();
        if magnitude < 4_194_304.0 {
            Some(round_small(y))
        } else if magnitude < SPACING_ONE {
            let shift = if y < 0.0 { -SPACING_ONE } else { SPACING_ONE };
            // At least 2^22 in magnitude: never zero.
            Some((y + shift) - shift)
        } else {
            // An integer already, not zero; false for NaN.
            (magnitude <= MAX_UNITS).then_some(y)
        }
    }

    /// [`Grid::round_units`] as an integer.
    #[cfg(feature = "link")]
    fn units(self, x: f32) -> Option<i64> {
        // An integer-valued `f32` within 2^40: `as` converts it exactly.
        self.round_units(x).map(|k| k as i64)
    }

    #[cfg(feature = "link")]
    fn value(self, k: i64) -> f32 {
        k as f32 * self.step
    }

    /// The grid value nearest `x`: `value(units(x))`, bit for bit, in `f32` only.
    fn snap(self, x: f32) -> Option<f32> {
        self.round_units(x).map(|k| k * self.step)
    }

    #[cfg(feature = "link")]
    /// The grid integer whose value is `x` bit for bit (`None` off the grid).
    fn exact_units(self, x: f32) -> Option<i64> {
        self.units(x)
            .filter(|k| self.value(*k).to_bits() == x.to_bits())
    }
}

/// The quaternion component recomputed from the three kept ones.
fn recomputed(kept: [f32; 3], negative: bool) -> f32 {
    let [a, b, c] = kept;
    // `1 - s` is neither NaN (finite kept components) nor `-0.0`, where `math::max`
    // (inline) and `f32::max` (a call on the Cortex-M4F) could differ.
    let magnitude = math::sqrt(math::max(1.0 - (a * a + b * b + c * c), 0.0));
    if negative {
        -magnitude
    } else {
        magnitude
    }
}

/// The quaternion `(w, x, y, z)` of a dropped index (3 for any above), its sign and
/// the three kept components in order.
fn assemble(dropped: usize, negative: bool, kept: [f32; 3]) -> [f32; 4] {
    let r = recomputed(kept, negative);
    let [a, b, c] = kept;
    match dropped {
        0 => [r, a, b, c],
        1 => [a, r, b, c],
        2 => [a, b, r, c],
        _ => [a, b, c, r],
    }
}

/// The three components of `q` other than `dropped` (3 for any above), in order.
fn kept(q: &[f32; 4], dropped: usize) -> [f32; 3] {
    let [w, x, y, z] = *q;
    match dropped {
        0 => [x, y, z],
        1 => [w, y, z],
        2 => [w, x, z],
        _ => [w, x, y],
    }
}

/// Index of the largest component in magnitude (the first of equal ones).
fn largest(q: &[f32; 4]) -> usize {
    let [w, x, y, z] = q.map(f32::abs);
    let (mut best, mut magnitude) = (0, w);
    for (i, c) in [(1, x), (2, y), (3, z)] {
        if c > magnitude {
            (best, magnitude) = (i, c);
        }
    }
    best
}

#[cfg(feature = "link")]
/// A quaternion's encoded form: dropped index, its sign, the kept grid integers.
type Orientation = (usize, bool, [i64; 3]);

/// `q / |q|` (its `w, x, y, z`), if `|q|` is finite and not zero: the arithmetic of
/// [`Pose::try_rotation`], so that learning may hand over the rotation its check made.
fn normalised(q: &[f32; 4]) -> Option<[f32; 4]> {
    let (norm, unit) = pose::normalise(q);
    math::is_finite_positive(norm).then_some([unit.w, unit.i, unit.j, unit.k])
}

/// A normalised quaternion on the grid: the largest component recomputed from the
/// other three snapped. A normalised component is below 1.25 in magnitude (below
/// `1 + 2^-23` unless squares round among the subnormals, where a square rounds
/// down by at most a third and one rounded to zero has a larger one beside it), so
/// its grid integer is below 2^22: [`round_small`] is [`Grid::snap`] for it, bit for
/// bit, and no range test is needed.
fn snap_unit(unit: &[f32; 4]) -> [f32; 4] {
    let dropped = largest(unit);
    let negative = unit.get(dropped).is_some_and(|c| *c < 0.0);
    let snapped =
        kept(unit, dropped).map(|c| round_small(c * ORIENTATION.scale) * ORIENTATION.step);
    assemble(dropped, negative, snapped)
}

#[cfg(feature = "link")]
/// The form of a quantised quaternion: the dropped index for which the other three
/// are on the grid and recompute it bit for bit (the largest first).
fn orientation_form(q: &[f32; 4]) -> Option<Orientation> {
    let first = largest(q);
    let order = [first, 0, 1, 2, 3];
    order.into_iter().find_map(|dropped| {
        let negative = q.get(dropped)?.is_sign_negative();
        let three = kept(q, dropped);
        let mut units = [0i64; 3];
        for (u, c) in units.iter_mut().zip(three) {
            *u = ORIENTATION.exact_units(c)?;
        }
        let back = assemble(dropped, negative, three);
        let same = back.iter().zip(q).all(|(a, b)| a.to_bits() == b.to_bits());
        same.then_some((dropped, negative, units))
    })
}

/// `sample` snapped to the grids (see the module doc); `index` names it in errors.
pub fn quantise_sample(sample: &DemoSample, index: usize) -> Result<DemoSample, Error> {
    quantise_with(sample, index, || normalised(&sample.pose.orientation))
}

/// [`quantise_sample`] of a sample learning has checked, whose orientation
/// `rotation` is as [`Pose::try_rotation`] made it: the same bits, without
/// normalising again.
pub(crate) fn quantise_checked(
    sample: &DemoSample,
    rotation: &UnitQuaternion<f32>,
    index: usize,
) -> Result<DemoSample, Error> {
    quantise_with(sample, index, || {
        Some([rotation.w, rotation.i, rotation.j, rotation.k])
    })
}

/// `sample` on the grids, its orientation normalised by `unit` (`None` refuses it).
#[inline(always)]
fn quantise_with(
    sample: &DemoSample,
    index: usize,
    unit: impl FnOnce() -> Option<[f32; 4]>,
) -> Result<DemoSample, Error> {
    let bad_pose = |fault| Error::BadSamplePose {
        sample: index,
        fault,
    };
    let mut position = [0.0; 3];
    for (p, c) in position.iter_mut().zip(sample.pose.position) {
        *p = POSITION.snap(c).ok_or(bad_pose(PoseFault::OutOfRange))?;
    }
    let orientation = snap_unit(&unit().ok_or(bad_pose(PoseFault::NotUnit))?);
    Ok(DemoSample {
        t: TIME
            .snap(sample.t)
            .ok_or(Error::BadTime { sample: index })?,
        pose: Pose {
            position,
            orientation,
        },
        gripper: GRIPPER
            .snap(sample.gripper)
            .ok_or(Error::BadToolValue { sample: index })?,
    })
}

/// A blend band position on its grid.
pub(crate) fn snap_blend(d_norm: f32) -> Option<f32> {
    BLEND.snap(d_norm)
}

impl<const N: usize, const M: usize, const S: usize> Program<N, M, S> {
    /// Snaps every stored sample (and blend band position) to the compact encoding's
    /// grids, within the module's stated bounds (what learning stores). The start
    /// frame `f_0` stays the first sample's pose (so that a start there is still
    /// the identity); the other frames and the segments stay as learned.
    pub fn quantise(&mut self) -> Result<(), Error> {
        for (j, stored) in self.samples.iter_mut().enumerate() {
            stored.sample = quantise_sample(&stored.sample, j)?;
            stored.blend_d_norm =
                snap_blend(stored.blend_d_norm).ok_or(Error::CorruptProgram { at: j })?;
        }
        self.start_at_first_sample();
        Ok(())
    }

    /// Puts the start frame `f_0` on the first stored sample's pose.
    pub(crate) fn start_at_first_sample(&mut self) {
        if let (Some(start), Some(first)) = (self.frames.first_mut(), self.samples.first()) {
            start.pose = first.sample.pose;
        }
    }
}

/// The byte stream (feature `link`, which brings postcard for the frames and segments).
#[cfg(feature = "link")]
mod codec {
    use heapless::Vec;

    use super::{assemble, orientation_form, BLEND, GRIPPER, ORIENTATION, POSITION, TIME};
    use crate::method::pose::Pose;
    use crate::method::program::{decode_seq, take, DemoSample, Program, StoredSample, NO_FRAME};
    use crate::Error;

    /// Tag bits of a sample.
    const TAG_DROPPED: u8 = 0b11;
    const TAG_NEGATIVE: u8 = 1 << 2;
    const TAG_BLEND: u8 = 1 << 3;
    const TAG_BLEND_FRAME: u8 = 1 << 4;
    const TAG_KNOWN: u8 = TAG_DROPPED | TAG_NEGATIVE | TAG_BLEND | TAG_BLEND_FRAME;

    /// A channel's prediction: the previous value plus, when `linear`, the previous step.
    #[derive(Clone, Copy)]
    struct Predictor {
        last: i64,
        step: i64,
        linear: bool,
    }

    impl Predictor {
        const fn new(linear: bool) -> Self {
            Predictor {
                last: 0,
                step: 0,
                linear,
            }
        }

        fn predict(&self) -> Option<i64> {
            if self.linear {
                self.last.checked_add(self.step)
            } else {
                Some(self.last)
            }
        }

        fn push(&mut self, value: i64) -> Option<()> {
            self.step = value.checked_sub(self.last)?;
            self.last = value;
            Some(())
        }
    }

    /// The channels of the sample stream, in their order in the bytes.
    const CHANNELS: usize = 9;
    /// Index of the blend band channel (only samples with a band carry it).
    const BLEND_CHANNEL: usize = 8;

    fn predictors() -> [Predictor; CHANNELS] {
        // t, x, y, z, three quaternion components linear; the gripper constant; the band linear.
        let mut p = [Predictor::new(true); CHANNELS];
        if let Some(gripper) = p.get_mut(7) {
            *gripper = Predictor::new(false);
        }
        p
    }

    /// Bytes written into a buffer, counting on past its end (so that a short buffer
    /// reports how many bytes were needed).
    struct Out<'a> {
        buf: &'a mut [u8],
        at: usize,
    }

    impl Out<'_> {
        fn byte(&mut self, b: u8) {
            if let Some(slot) = self.buf.get_mut(self.at) {
                *slot = b;
            }
            self.at = self.at.saturating_add(1);
        }

        fn varint(&mut self, mut v: u64) {
            while v >= 0x80 {
                self.byte((v as u8) | 0x80);
                v >>= 7;
            }
            self.byte(v as u8);
        }

        fn residual(
            &mut self,
            predictor: &mut Predictor,
            value: i64,
            sample: usize,
        ) -> Result<(), Error> {
            let not_on_grid = Error::NotOnGrid { sample };
            let r = value
                .checked_sub(predictor.predict().ok_or(not_on_grid)?)
                .ok_or(not_on_grid)?;
            self.varint(((r << 1) ^ (r >> 63)) as u64);
            predictor.push(value).ok_or(not_on_grid)
        }
    }

    impl postcard::ser_flavors::Flavor for &mut Out<'_> {
        type Output = ();

        fn try_push(&mut self, data: u8) -> postcard::Result<()> {
            self.byte(data);
            Ok(())
        }

        fn finalize(self) -> postcard::Result<()> {
            Ok(())
        }
    }

    /// Bytes read off the front, with the offset for errors.
    struct In<'a> {
        rest: &'a [u8],
    }

    impl In<'_> {
        fn byte(&mut self) -> Option<u8> {
            let (&b, tail) = self.rest.split_first()?;
            self.rest = tail;
            Some(b)
        }

        fn varint(&mut self) -> Option<u64> {
            let mut v: u64 = 0;
            for shift in (0..64).step_by(7) {
                let b = self.byte()?;
                v |= u64::from(b & 0x7f).checked_shl(shift)?;
                if b & 0x80 == 0 {
                    // A tenth byte may carry only the top bit.
                    return (shift < 63 || b <= 1).then_some(v);
                }
            }
            None
        }

        fn residual(&mut self, predictor: &mut Predictor) -> Option<i64> {
            let z = self.varint()?;
            let r = ((z >> 1) as i64) ^ -((z & 1) as i64);
            let value = predictor.predict()?.checked_add(r)?;
            predictor.push(value)?;
            Some(value)
        }
    }

    impl<const N: usize, const M: usize, const S: usize> Program<N, M, S> {
        /// Writes the compact encoding into `out`; returns the bytes written. A sample
        /// not on the grids ([`Program::quantise`] was not run) is refused with
        /// [`Error::NotOnGrid`]; a short `out` with [`Error::OutputTooSmall`] naming the
        /// bytes needed (an empty `out` measures the encoding).
        pub fn encode_compact(&self, out: &mut [u8]) -> Result<usize, Error> {
            let mut o = Out { buf: out, at: 0 };
            let head = (
                &self.frames,
                &self.segments,
                self.has_gripper,
                self.up,
                self.demo_motion,
            );
            postcard::serialize_with_flavor(&head, &mut o)
                .map_err(|_| Error::CorruptProgram { at: 0 })?;
            o.varint(self.samples.len() as u64);
            let mut predictors = predictors();
            let mut blend_frame = NO_FRAME;
            for (j, stored) in self.samples.iter().enumerate() {
                let not_on_grid = Error::NotOnGrid { sample: j };
                let s = &stored.sample;
                let (dropped, negative, kept) =
                    orientation_form(&s.pose.orientation).ok_or(not_on_grid)?;
                let has_blend = stored.blend_frame != NO_FRAME;
                let new_frame = has_blend && stored.blend_frame != blend_frame;
                let mut tag = (dropped as u8) & TAG_DROPPED;
                for (bit, set) in [
                    (TAG_NEGATIVE, negative),
                    (TAG_BLEND, has_blend),
                    (TAG_BLEND_FRAME, new_frame),
                ] {
                    if set {
                        tag |= bit;
                    }
                }
                o.byte(tag);
                if new_frame {
                    o.byte(stored.blend_frame);
                    blend_frame = stored.blend_frame;
                }
                let [x, y, z] = s.pose.position;
                let [a, b, c] = kept;
                let units = [
                    TIME.exact_units(s.t),
                    POSITION.exact_units(x),
                    POSITION.exact_units(y),
                    POSITION.exact_units(z),
                    Some(a),
                    Some(b),
                    Some(c),
                    GRIPPER.exact_units(s.gripper),
                    BLEND.exact_units(stored.blend_d_norm),
                ];
                let channels = if has_blend { CHANNELS } else { BLEND_CHANNEL };
                for (predictor, value) in predictors.iter_mut().zip(units).take(channels) {
                    o.residual(predictor, value.ok_or(not_on_grid)?, j)?;
                }
                if !has_blend && stored.blend_d_norm.to_bits() != 0 {
                    return Err(not_on_grid);
                }
            }
            if o.at > o.buf.len() {
                return Err(Error::OutputTooSmall { needed: o.at });
            }
            Ok(o.at)
        }

        /// The length of [`Program::encode_compact`]'s bytes.
        pub fn compact_len(&self) -> Result<usize, Error> {
            match self.encode_compact(&mut []) {
                Err(Error::OutputTooSmall { needed }) => Ok(needed),
                other => other,
            }
        }

        /// Decodes [`Program::encode_compact`]'s bytes into `self`, in place (no stack
        /// temporary of the program's size); returns the bytes used. Bad bytes give
        /// [`Error::CorruptProgram`] (frames, segments) or [`Error::UndecodableSample`]
        /// naming the sample; `self` is left empty then. Call [`Program::validate`]
        /// before use, as for any program from outside.
        pub fn decode_compact(&mut self, bytes: &[u8]) -> Result<usize, Error> {
            self.clear();
            let mut input = In { rest: bytes };
            let result = self.decode_compact_fields(&mut input);
            if result.is_err() {
                self.clear();
            }
            result.map(|()| bytes.len().saturating_sub(input.rest.len()))
        }

        fn decode_compact_fields(&mut self, input: &mut In<'_>) -> Result<(), Error> {
            decode_seq(
                &mut input.rest,
                &mut self.frames,
                Error::TooManyFrames { capacity: M },
            )?;
            decode_seq(
                &mut input.rest,
                &mut self.segments,
                Error::TooManySegments { capacity: S },
            )?;
            self.has_gripper = take(&mut input.rest)?;
            self.up = take(&mut input.rest)?;
            self.demo_motion = take(&mut input.rest)?;
            let count = input
                .varint()
                .ok_or(Error::UndecodableSample { sample: 0 })?;
            if count > N as u64 {
                return Err(Error::TooManySamples { capacity: N });
            }
            let mut predictors = predictors();
            let mut blend_frame = NO_FRAME;
            let mut segment = 0usize;
            for j in 0..count as usize {
                let stored = decode_sample(input, &mut predictors, &mut blend_frame)
                    .ok_or(Error::UndecodableSample { sample: j })?;
                while self
                    .segments
                    .get(segment)
                    .is_some_and(|seg| (seg.last as usize) < j)
                {
                    segment += 1;
                }
                let stored = StoredSample {
                    segment: u16::try_from(segment).map_err(|_| Error::CorruptProgram { at: j })?,
                    ..stored
                };
                self.samples
                    .push(stored)
                    .map_err(|_| Error::TooManySamples { capacity: N })?;
            }
            Ok(())
        }
    }

    /// One sample off the front of `input` (its segment index left 0).
    fn decode_sample(
        input: &mut In<'_>,
        predictors: &mut [Predictor; CHANNELS],
        blend_frame: &mut u8,
    ) -> Option<StoredSample> {
        let tag = input.byte()?;
        if tag & !TAG_KNOWN != 0 {
            return None;
        }
        let has_blend = tag & TAG_BLEND != 0;
        if tag & TAG_BLEND_FRAME != 0 {
            if !has_blend {
                return None;
            }
            *blend_frame = input.byte()?;
        }
        if has_blend && *blend_frame == NO_FRAME {
            return None;
        }
        let channels = if has_blend { CHANNELS } else { BLEND_CHANNEL };
        let mut units: Vec<i64, CHANNELS> = Vec::new();
        for predictor in predictors.iter_mut().take(channels) {
            units.push(input.residual(predictor)?).ok()?;
        }
        let unit = |i: usize| units.get(i).copied().unwrap_or(0);
        let kept = [4, 5, 6].map(|i| ORIENTATION.value(unit(i)));
        let dropped = usize::from(tag & TAG_DROPPED);
        let orientation = assemble(dropped, tag & TAG_NEGATIVE != 0, kept);
        Some(StoredSample {
            sample: DemoSample {
                t: TIME.value(unit(0)),
                pose: Pose {
                    position: [1, 2, 3].map(|i| POSITION.value(unit(i))),
                    orientation,
                },
                gripper: GRIPPER.value(unit(7)),
            },
            segment: 0,
            blend_frame: if has_blend { *blend_frame } else { NO_FRAME },
            blend_d_norm: if has_blend { BLEND.value(unit(8)) } else { 0.0 },
        })
    }
}

#[cfg(all(test, feature = "link"))]
mod tests {
    use super::*;
    use crate::{learn, LearnConfig};

    fn program() -> Program<64, 2, 4> {
        let demo: heapless::Vec<DemoSample, 64> = (0..40)
            .map(|j| DemoSample {
                t: j as f32 * 0.01,
                pose: Pose {
                    position: [0.3 + 0.005 * j as f32, 0.1, 0.4],
                    orientation: [0.0, 1.0, 0.0, 0.0],
                },
                gripper: 0.05,
            })
            .collect();
        let mut p = Program::new();
        learn(&demo, &[], &LearnConfig::default(), &mut p).unwrap();
        p
    }

    #[test]
    fn errors_name_the_sample() {
        let mut p = program();
        let len = p.compact_len().unwrap();
        let mut bytes = [0u8; 1024];
        assert_eq!(p.encode_compact(&mut bytes), Ok(len));
        // Cut inside the last sample: that sample is named.
        let mut decoded = Program::<64, 2, 4>::new();
        assert_eq!(
            decoded.decode_compact(&bytes[..len - 1]),
            Err(Error::UndecodableSample { sample: 39 })
        );
        assert!(decoded.samples().is_empty());
        // A sample moved off the grid is refused by name.
        let t = &mut p.samples[17].sample.t;
        *t = f32::from_bits(t.to_bits() + 1);
        assert_eq!(
            p.encode_compact(&mut bytes),
            Err(Error::NotOnGrid { sample: 17 })
        );
        p.quantise().unwrap();
        assert_eq!(p.encode_compact(&mut bytes), Ok(len));
    }
}
