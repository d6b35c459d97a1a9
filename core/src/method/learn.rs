//! Learning: frames, distance thresholds, the segmentation `U`, the weights `W`
//! with the transfer rule, and the segments of a [`Program`].

use heapless::Vec;
use nalgebra::UnitQuaternion;

use crate::math;
use crate::method::compact::{self, quantise_checked};
use crate::method::motion::MotionMeter;
use crate::method::program::{
    DemoSample, Distance, Euclidean, Frame, LearnConfig, Name, Program, SceneObject, Segment,
    SegmentKind, StoredSample, NO_FRAME,
};
use crate::{Error, Pose};

/// Learns `program` from one demonstration and the objects of its scene with the
/// spatial Euclidean distance. `f_0` is the pose of the first sample.
pub fn learn<const N: usize, const M: usize, const S: usize>(
    demo: &[DemoSample],
    objects: &[SceneObject],
    config: &LearnConfig,
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    learn_with(demo, objects, config, &Euclidean, program)
}

/// [`learn`] with a caller-chosen distance function. On error `program` is left empty.
/// Time O(n m), no allocation.
pub fn learn_with<D: Distance, const N: usize, const M: usize, const S: usize>(
    demo: &[DemoSample],
    objects: &[SceneObject],
    config: &LearnConfig,
    distance: &D,
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    // Cleared in place: a `Program::new()` temporary would need the program's whole
    // size on the stack.
    program.clear();
    let result = fill(demo, objects, config, distance, program);
    if result.is_err() {
        program.clear();
    }
    result
}

fn fill<D: Distance, const N: usize, const M: usize, const S: usize>(
    demo: &[DemoSample],
    objects: &[SceneObject],
    config: &LearnConfig,
    distance: &D,
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    // The demonstration's peaks are measured and its samples stored on the compact
    // encoding's grids (what the program keeps is what the encoding carries, bit for
    // bit) while they are checked, from the rotations the check has made. A
    // quantisation error is returned where the whole program's used to be, after
    // the passes below, and a sample past `N` is refused once all are checked.
    let mut meter = MotionMeter::new();
    let mut quantise_error = None;
    check_demo_each(demo, |j, s, rotation| {
        meter.push_checked(s.t, &s.pose.point(), rotation);
        let sample = match quantise_checked(s, rotation, j) {
            Ok(quantised) => quantised,
            // Any sample will do: the program is cleared with the error (a
            // constant one keeps the quantised sample out of memory until stored).
            Err(e) => {
                quantise_error.get_or_insert(e);
                DemoSample {
                    t: 0.0,
                    pose: Pose::IDENTITY,
                    gripper: 0.0,
                }
            }
        };
        let stored = StoredSample {
            sample,
            segment: u16::from(NO_FRAME),
            blend_frame: NO_FRAME,
            blend_d_norm: 0.0,
        };
        // Full only when `demo.len() > N`, refused below.
        let _ = program.samples.push(stored);
    })?;
    if demo.len() > N {
        return Err(Error::TooManySamples { capacity: N });
    }
    let up_ok = config.up.iter().all(|c| c.is_finite()) && config.up.iter().any(|c| *c != 0.0);
    if !(up_ok && config.core_scale.is_finite() && config.core_scale >= 0.0) {
        return Err(Error::BadConfig);
    }
    program.up = config.up;
    build_frames(demo, objects, config, &mut program.frames)?;
    assign(demo, distance, program)?;
    segment(program)?;
    derive_blend(program)?;
    derive_reach(demo, config.core_scale, program)?;
    if let Some(e) = quantise_error {
        return Err(e);
    }
    program.start_at_first_sample();
    program.demo_motion = meter.stats();
    Ok(())
}

/// The shortest time between two samples accepted, seconds: no recorder samples a
/// tool pose at more than 10 kHz, and `f32` times of a few minutes resolve about
/// 10 us, so shorter steps only make speeds meaningless.
pub const MIN_SAMPLE_STEP: f32 = 1e-4;
/// The longest time between two samples accepted, seconds: a longer step is a
/// clock jump, not a pause (a pause is recorded as samples that do not move).
pub const MAX_SAMPLE_STEP: f32 = 3600.0;

pub(crate) fn check_demo(demo: &[DemoSample]) -> Result<(), Error> {
    check_demo_each(demo, |_, _, _| ())
}

/// [`check_demo`], calling `each` with every sample's index and the sample once it
/// has passed, and its orientation as
/// [`Pose::try_rotation`](crate::Pose::try_rotation) gives it.
fn check_demo_each(
    demo: &[DemoSample],
    mut each: impl FnMut(usize, &DemoSample, &UnitQuaternion<f32>),
) -> Result<(), Error> {
    if demo.is_empty() {
        return Err(Error::EmptyDemonstration);
    }
    let mut previous_t = f32::NEG_INFINITY;
    for (sample, s) in demo.iter().enumerate() {
        let step = s.t - previous_t;
        // A step within the range makes the time finite and increasing: the tests
        // that name the fault run only when it is not (always for sample 0, whose
        // step from minus infinity is infinite).
        if !(MIN_SAMPLE_STEP..=MAX_SAMPLE_STEP).contains(&step) {
            if !s.t.is_finite() {
                return Err(Error::BadTime { sample });
            }
            if s.t <= previous_t {
                return Err(Error::TimeNotIncreasing { sample });
            }
            if sample > 0 {
                return Err(Error::TimeStepOutOfRange { sample, step });
            }
        }
        let isometry = s
            .pose
            .try_isometry()
            .map_err(|fault| Error::BadSamplePose { sample, fault })?;
        if !s.gripper.is_finite() {
            return Err(Error::BadToolValue { sample });
        }
        each(sample, s, &isometry.rotation);
        previous_t = s.t;
    }
    Ok(())
}

/// `f_0` from the first sample, then one frame per object, with `d_max`/`d_blend`
/// from (in order of precedence) the object's override, the call's override, the rules
/// `d_max = min(2 s_max, o_min)`, `d_blend = min(1.5 d_max, o_min)`.
fn build_frames<const M: usize>(
    demo: &[DemoSample],
    objects: &[SceneObject],
    config: &LearnConfig,
    frames: &mut Vec<Frame, M>,
) -> Result<(), Error> {
    let first = demo.first().ok_or(Error::EmptyDemonstration)?;
    let start = Name::try_from("start").map_err(|_| Error::BadThreshold { frame: 0 })?;
    // Frame indices are stored as `u8` with `NO_FRAME` (255) meaning "none", so at
    // most 255 frames whatever `M` is (frame 255 was silently never assigned, and
    // frames past it failed with a capacity of `M`).
    let capacity = M.min(usize::from(NO_FRAME));
    let too_many = Error::TooManyFrames { capacity };
    if objects.len() >= capacity {
        return Err(too_many);
    }
    frames
        .push(Frame {
            name: start.clone(),
            kind: start,
            pose: first.pose,
            radius: 0.0,
            d_max: 0.0,
            d_blend: 0.0,
        })
        .map_err(|_| too_many)?;
    for (object, o) in objects.iter().enumerate() {
        o.pose
            .check()
            .map_err(|fault| Error::BadObjectPose { object, fault })?;
        let frame = object.saturating_add(1);
        let nonneg = |v: f32| v.is_finite() && v >= 0.0;
        if !nonneg(o.radius) || !o.d_max.is_none_or(nonneg) || !o.d_blend.is_none_or(nonneg) {
            return Err(Error::BadThreshold { frame });
        }
        frames
            .push(Frame {
                name: o.name.clone(),
                kind: o.kind.clone(),
                pose: o.pose,
                radius: o.radius,
                d_max: 0.0,
                d_blend: 0.0,
            })
            .map_err(|_| too_many)?;
    }

    // s_max is the largest bounding-sphere *diameter*; o_min half the smallest
    // distance between any two frames, f_0 included.
    let s_max = objects.iter().map(|o| 2.0 * o.radius).fold(0.0, f32::max);
    let mut o_min = f32::INFINITY;
    for (a, fa) in frames.iter().enumerate() {
        for (b, fb) in frames.iter().enumerate().skip(a.saturating_add(1)) {
            let half = 0.5 * math::norm(&(fa.pose.point() - fb.pose.point()));
            if !(half > 0.0) {
                return Err(Error::CoincidentFrames { a, b });
            }
            o_min = o_min.min(half);
        }
    }
    let rule_d_max = (2.0 * s_max).min(o_min);
    let call_d_max = config.d_max.unwrap_or(rule_d_max);
    let call_d_blend = config.d_blend;
    let has_objects = !objects.is_empty();
    for (i, frame) in frames.iter_mut().enumerate() {
        let object = i.checked_sub(1).and_then(|k| objects.get(k));
        let d_max = object.and_then(|o| o.d_max).unwrap_or(call_d_max);
        // With no objects at all there is nothing to adapt to: every sample stays
        // with f_0 (see `assign`), so its thresholds stay 0.
        let d_max = if has_objects { d_max } else { 0.0 };
        let d_blend = object
            .and_then(|o| o.d_blend)
            .or(call_d_blend)
            .unwrap_or((1.5 * d_max).min(o_min.max(d_max)));
        let d_blend = if has_objects { d_blend } else { 0.0 };
        if !(d_max.is_finite() && d_max >= 0.0 && d_blend.is_finite() && d_blend >= d_max) {
            return Err(Error::BadThreshold { frame: i });
        }
        if has_objects && !(d_max > 0.0) {
            return Err(Error::ZeroThreshold { frame: i });
        }
        frame.d_max = d_max;
        frame.d_blend = d_blend;
    }
    Ok(())
}

/// The nearest frame of a sample and its distance, compared by [`Distance::key`]
/// (for [`Euclidean`](crate::Euclidean) the squared distance: one square root per
/// sample instead of one per frame); ties go to the lowest index so that every run
/// is reproducible.
fn nearest<D: Distance>(
    frames: &[Frame],
    distance: &D,
    sample_index: usize,
    sample: &DemoSample,
) -> Result<(usize, f32), Error> {
    let mut best: Option<(usize, f32)> = None;
    // Every key must be finite and non-negative. One test for all: their sum is not
    // finite if one is not, their minimum negative if one is; the first culprit is
    // looked for only when it fails (or the sum overflows).
    let mut sum = 0.0;
    for (frame, f) in frames.iter().enumerate() {
        let key = distance.key(f, sample);
        sum += key;
        if best.is_none_or(|(_, best_key)| key < best_key) {
            best = Some((frame, key));
        }
    }
    let (frame, key) = best.ok_or(Error::CorruptProgram { at: 0 })?;
    if !(math::is_finite_non_negative(key) && math::is_finite_non_negative(sum)) {
        for (frame, f) in frames.iter().enumerate() {
            if !math::is_finite_non_negative(distance.key(f, sample)) {
                return Err(Error::BadDistance {
                    sample: sample_index,
                    frame,
                });
            }
        }
    }
    let d = distance.distance_of_key(key);
    if !math::is_finite_non_negative(d) {
        return Err(Error::BadDistance {
            sample: sample_index,
            frame,
        });
    }
    Ok((frame, d))
}

/// Pass 1, the matrix `U`, from the demonstrated samples into the stored ones:
/// `segment` temporarily holds the assigned frame (or `NO_FRAME`), `blend_frame` and
/// `blend_d_norm` the nearest frame and its distance (for [`derive_blend`]).
/// `u_ij = 1` iff `f_i` is the nearest frame and `dist < d_max` of that frame.
fn assign<D: Distance, const N: usize, const M: usize, const S: usize>(
    demo: &[DemoSample],
    distance: &D,
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    if program.samples.len() != demo.len() {
        return Err(Error::TooManySamples { capacity: N });
    }
    let frames = &program.frames;
    for (j, (sample, stored)) in demo.iter().zip(program.samples.iter_mut()).enumerate() {
        let (frame, d) = nearest(frames, distance, j, sample)?;
        let within = frames.get(frame).is_some_and(|f| d < f.d_max);
        // Below NO_FRAME: `build_frames` keeps at most 255 frames.
        let nearest_frame =
            u8::try_from(frame).map_err(|_| Error::TooManyFrames { capacity: M })?;
        let assigned = if within {
            u16::from(nearest_frame)
        } else {
            u16::from(NO_FRAME)
        };
        stored.segment = assigned;
        stored.blend_frame = nearest_frame;
        stored.blend_d_norm = d;
    }
    Ok(())
}

fn assigned_frame(stored: &StoredSample) -> Option<u8> {
    u8::try_from(stored.segment).ok().filter(|f| *f != NO_FRAME)
}

/// Pass 2, the weights `W` and the segments. An unassigned run takes
/// `0.5 u_p + 0.5 u_s`: a transfer from `p` to `s`; the same frame on both sides
/// keeps the run with that frame (leave and return); no `s` (tail) gives `p`, no `p`
/// (head) gives `s`, neither gives `f_0`.
fn segment<const N: usize, const M: usize, const S: usize>(
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    let n = program.samples.len();
    let mut j = 0usize;
    let mut previous: Option<u8> = None;
    while j < n {
        let rest = program.samples.get(j..).unwrap_or_default();
        let here = rest.first().and_then(assigned_frame);
        // The run of samples from `j` assigned as `j` is (the raw fields compared:
        // each holds a frame below `NO_FRAME` or `NO_FRAME` until its run is pushed).
        let raw = rest.first().map(|s| s.segment);
        let end = rest
            .iter()
            .position(|s| Some(s.segment) != raw)
            .map_or(n, |run| j + run);
        let kind = match here {
            Some(frame) => SegmentKind::Object { frame },
            None => {
                let next = program.samples.get(end).and_then(assigned_frame);
                match (previous, next) {
                    (Some(p), Some(s)) if p != s => SegmentKind::Transfer { from: p, to: s },
                    (Some(frame), _) | (None, Some(frame)) => SegmentKind::Object { frame },
                    (None, None) => SegmentKind::Object { frame: 0 },
                }
            }
        };
        if let Some(frame) = here {
            previous = Some(frame);
        }
        push_run(program, kind, j, end)?;
        j = end;
    }
    Ok(())
}

/// Labels samples `first..end` with `kind`, extending the last segment when it has
/// the same kind (maximal runs).
fn push_run<const N: usize, const M: usize, const S: usize>(
    program: &mut Program<N, M, S>,
    kind: SegmentKind,
    first: usize,
    end: usize,
) -> Result<(), Error> {
    let last = end.saturating_sub(1);
    let last_u32 = u32::try_from(last).map_err(|_| Error::TooManySamples { capacity: N })?;
    let first_u32 = u32::try_from(first).map_err(|_| Error::TooManySamples { capacity: N })?;
    let too_many = Error::TooManySegments {
        capacity: S.min(usize::from(u16::MAX)),
    };
    match program.segments.last_mut() {
        Some(seg) if seg.kind == kind => {
            seg.last = last_u32;
            seg.reach_last = last_u32;
        }
        _ => {
            program
                .segments
                .push(Segment {
                    kind,
                    first: first_u32,
                    last: last_u32,
                    reach_first: first_u32,
                    reach_last: last_u32,
                })
                .map_err(|_| too_many)?;
        }
    }
    let index = program.segments.len().saturating_sub(1);
    let index = u16::try_from(index).map_err(|_| too_many)?;
    for stored in program.samples.get_mut(first..end).unwrap_or_default() {
        stored.segment = index;
    }
    Ok(())
}

/// Pass 3, per transfer sample: its blend band, measured in the demonstration, to
/// the nearest frame (which [`assign`] left in `blend_frame` and `blend_d_norm`);
/// every other sample gets none.
fn derive_blend<const N: usize, const M: usize, const S: usize>(
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    let count = program.samples.len();
    for seg in &program.segments {
        let first = seg.first as usize;
        let samples =
            program
                .samples
                .get_mut(first..=seg.last as usize)
                .ok_or(Error::CorruptProgram {
                    at: first.max(count),
                })?;
        if !matches!(seg.kind, SegmentKind::Transfer { .. }) {
            for stored in samples {
                (stored.blend_frame, stored.blend_d_norm) = (NO_FRAME, 0.0);
            }
            continue;
        }
        for (j, stored) in (first..).zip(samples) {
            let bad = Error::CorruptProgram { at: j };
            let (frame, d) = (stored.blend_frame, stored.blend_d_norm);
            let f = program.frames.get(usize::from(frame)).ok_or(bad)?;
            let band = f.d_blend - f.d_max;
            let in_band = d > f.d_max && d < f.d_blend && band > 0.0;
            (stored.blend_frame, stored.blend_d_norm) = if in_band {
                let d_norm = ((d - f.d_max) / band).clamp(0.0, 1.0);
                (frame, compact::snap_blend(d_norm).ok_or(bad)?)
            } else {
                (NO_FRAME, 0.0)
            };
        }
    }
    Ok(())
}

/// Pass 4, per transfer: how far a widened window may reach into the neighbouring
/// object segments: up to the frame's core (`core_scale * radius` from its origin),
/// not at all into a segment that never enters its frame's core, and, when the
/// neighbour is shared with another transfer, up to its midpoint.
fn derive_reach<const N: usize, const M: usize, const S: usize>(
    demo: &[DemoSample],
    core_scale: f32,
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    let count = program.segments.len();
    for k in 0..count {
        let bad = Error::CorruptProgram { at: k };
        let seg = *program.segments.get(k).ok_or(bad)?;
        let SegmentKind::Transfer { from, to } = seg.kind else {
            continue;
        };
        let before = *program
            .segments
            .get(k.checked_sub(1).ok_or(bad)?)
            .ok_or(bad)?;
        let after = *program.segments.get(k.saturating_add(1)).ok_or(bad)?;
        let shared_before = k >= 2;
        let shared_after = k.saturating_add(2) < count;
        let mid = |s: &Segment| s.first + (s.last - s.first) / 2;
        // Never past the neighbour's midpoint if another transfer uses its other half.
        let floor = if shared_before {
            mid(&before).saturating_add(1)
        } else {
            before.first
        };
        let ceiling = if shared_after {
            mid(&after)
        } else {
            after.last
        };
        let outside = |frame: u8, j: u32| -> bool {
            // The demonstrated positions (the stored ones are quantised).
            match (program.frames.get(usize::from(frame)), demo.get(j as usize)) {
                (Some(f), Some(s)) => {
                    math::norm(&(s.pose.point() - f.pose.point())) >= core_scale * f.radius
                }
                _ => false,
            }
        };
        // An object whose core the segment never enters is handled from outside its
        // radius (pushed from its side, or bigger than stated): its whole segment is
        // the manipulation and stays rigid with it. A frame without a core (`f_0`,
        // radius 0) may be reached into as far as the rules above allow.
        let reachable = |frame: u8, s: &Segment| -> bool {
            let cored = program
                .frames
                .get(usize::from(frame))
                .is_some_and(|f| core_scale * f.radius > 0.0);
            !cored || (s.first..=s.last).any(|j| !outside(frame, j))
        };
        let mut reach_first = seg.first;
        if reachable(from, &before) {
            while reach_first > floor && outside(from, reach_first - 1) {
                reach_first -= 1;
            }
        }
        let mut reach_last = seg.last;
        if reachable(to, &after) {
            while reach_last < ceiling && outside(to, reach_last + 1) {
                reach_last += 1;
            }
        }
        let seg = program.segments.get_mut(k).ok_or(bad)?;
        seg.reach_first = reach_first;
        seg.reach_last = reach_last;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Pose;

    /// A value beyond its grid's range (here a gripper beyond 2^20 m, which the check
    /// accepts as finite) is refused naming the first such sample, and only after the
    /// errors of the passes before the quantisation (here a bad `up`), as when the
    /// whole program was quantised at the end.
    #[test]
    fn quantisation_errors_keep_their_place() {
        let mut demo: Vec<DemoSample, 16> = (0..10u8)
            .map(|j| DemoSample {
                t: f32::from(j) * 0.01,
                pose: Pose {
                    position: [0.3 + 0.01 * f32::from(j), 0.1, 0.4],
                    orientation: [0.0, 1.0, 0.0, 0.0],
                },
                gripper: 0.05,
            })
            .collect();
        for (j, gripper) in [(4, 2e6), (7, 3e6)] {
            if let Some(s) = demo.get_mut(j) {
                s.gripper = gripper;
            }
        }
        let mut program = Program::<16, 2, 4>::new();
        let config = LearnConfig::default();
        assert_eq!(
            learn(&demo, &[], &config, &mut program),
            Err(Error::BadToolValue { sample: 4 })
        );
        assert!(program.samples.is_empty());
        let no_up = LearnConfig {
            up: [0.0; 3],
            ..config
        };
        assert_eq!(
            learn(&demo, &[], &no_up, &mut program),
            Err(Error::BadConfig)
        );
    }
}
