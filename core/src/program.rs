//! Learning: frames, distance thresholds, the segmentation `U`, the weights `W`
//! with the transfer rule, and the segments of a [`Program`].

use heapless::Vec;
use serde::{Deserialize, Serialize};

use crate::motion::{MotionMeter, MotionStats};
use crate::pose::Pose;
use crate::Error;

/// Object names and kinds: at most 15 bytes of UTF-8 (16 bytes of RAM).
pub type Name = heapless::String<15, u8>;

/// Frame index value meaning "no frame".
pub const NO_FRAME: u8 = u8::MAX;

/// One demonstrated sample `t_j`: time in seconds, tool pose in the world (robot
/// base) frame (`tool2world`), and the tool operation (gripper opening in metres;
/// `0.0` when the demonstration has no gripper channel).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DemoSample {
    /// Seconds.
    pub t: f32,
    /// `tool2world`.
    pub pose: Pose,
    /// Gripper opening, metres; copied, never transformed.
    pub gripper: f32,
}

/// An object of a scene: its kind (what matching uses), name, pose (`object2world`),
/// bounding-sphere radius (metres) and optional per-object threshold overrides.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SceneObject {
    /// Object name, e.g. `cup_left`.
    pub name: Name,
    /// Object kind, e.g. `cup`.
    pub kind: Name,
    /// `object2world`.
    pub pose: Pose,
    /// Bounding-sphere radius, metres.
    pub radius: f32,
    /// Overrides `d_max` for this object (metres).
    pub d_max: Option<f32>,
    /// Overrides `d_blend` for this object (metres).
    pub d_blend: Option<f32>,
}

/// Learning settings. `Default` is the paper's rules with gravity along `-z`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LearnConfig {
    /// Overrides the `d_max` rule for every frame without its own override.
    pub d_max: Option<f32>,
    /// Overrides the `d_blend` rule likewise.
    pub d_blend: Option<f32>,
    /// The world's up direction (negative gravity), need not be unit.
    pub up: [f32; 3],
    /// Core of each object, as a multiple of its bounding-sphere radius: samples
    /// nearer than `core_scale * radius` to an object's origin stay rigid with it
    /// under every transfer model (that is where it is touched); the two-frame
    /// model may spread a transfer's correction over the rest of the neighbouring
    /// object segments (see [`Segment::reach_first`]). `f_0` (radius 0) has no core.
    pub core_scale: f32,
}

impl Default for LearnConfig {
    fn default() -> Self {
        LearnConfig {
            d_max: None,
            d_blend: None,
            up: [0.0, 0.0, 1.0],
            core_scale: 1.0,
        }
    }
}

/// A reference frame of the program: `f_0` (the start) or an object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Frame {
    /// `start` for `f_0`, else the object's name.
    pub name: Name,
    /// `start` for `f_0`, else the object's kind.
    pub kind: Name,
    /// `frame2world` in the demonstration.
    pub pose: Pose,
    /// Bounding-sphere radius (0 for `f_0`).
    pub radius: f32,
    /// Hull radius: samples nearer than this belong to the frame.
    pub d_max: f32,
    /// Outer radius of the blend band (`>= d_max`).
    pub d_blend: f32,
}

/// What a segment's samples are tied to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SegmentKind {
    /// Moves rigidly with frame `frame`.
    Object {
        /// Frame index.
        frame: u8,
    },
    /// A transfer motion from frame `from` to frame `to`.
    Transfer {
        /// Preceding frame `p`.
        from: u8,
        /// Subsequent frame `s`.
        to: u8,
    },
}

/// A maximal run of samples with the same assignment, `first..=last`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Segment {
    /// What the samples are tied to.
    pub kind: SegmentKind,
    /// First sample index.
    pub first: u32,
    /// Last sample index (inclusive).
    pub last: u32,
    /// For transfers: the earliest sample a widened transfer window may start at.
    /// The samples `reach_first..first` lie in the preceding object segment but
    /// outside its frame's core (and after that segment's midpoint when another
    /// transfer precedes it). Equals `first` for object segments.
    pub reach_first: u32,
    /// For transfers: the latest sample a widened window may end at, likewise in
    /// the following object segment. Equals `last` for object segments.
    pub reach_last: u32,
}

/// A demonstrated sample as the program stores it: the sample itself plus what
/// learning derived for it, so that reproducing it is O(1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct StoredSample {
    /// The demonstrated sample (bits as given).
    pub sample: DemoSample,
    /// Index of the segment holding it.
    pub segment: u16,
    /// Frame whose blend band the sample lies in ([`NO_FRAME`] if none; only transfer
    /// samples have one).
    pub blend_frame: u8,
    /// Position in that band, `(dist - d_max) / (d_blend - d_max)` in `(0, 1)`.
    pub blend_d_norm: f32,
}

/// Bytes of RAM per stored sample.
pub const BYTES_PER_SAMPLE: usize = core::mem::size_of::<StoredSample>();
const _: () = assert!(BYTES_PER_SAMPLE == 44);

/// A replaceable distance function `dist(f_i, t_j) >= 0` (the paper names spatial,
/// temporal and other ones).
pub trait Distance {
    /// Distance of sample `sample` to frame `frame`, in the unit of `d_max`.
    fn distance(&self, frame: &Frame, sample: &DemoSample) -> f32;
}

/// The paper's spatial Euclidean distance between the tool position and the frame origin.
#[derive(Clone, Copy, Debug, Default)]
pub struct Euclidean;

impl Distance for Euclidean {
    fn distance(&self, frame: &Frame, sample: &DemoSample) -> f32 {
        (sample.pose.point() - frame.pose.point()).norm()
    }
}

/// A learned task: the demonstration, its frames and its segments, in fixed
/// capacity: `N` samples, `M` frames (start + objects), `S` segments.
///
/// RAM: `size_of::<Program<N, M, S>>()` is at most
/// `N * BYTES_PER_SAMPLE + M * BYTES_PER_FRAME + S * BYTES_PER_SEGMENT + PROGRAM_OVERHEAD`
/// (asserted below).
///
/// ```
/// use teachonce_core::{learn, DemoSample, LearnConfig, Pose, Program, SceneObject};
/// let down = [0.0, 1.0, 0.0, 0.0];
/// let demo: Vec<DemoSample> = (0..100)
///     .map(|j| {
///         let s = j as f32 / 99.0;
///         DemoSample { t: j as f32 * 0.01,
///                      pose: Pose { position: [0.3 + 0.3 * s, 0.0, 0.4 - 0.35 * s], orientation: down },
///                      gripper: 0.08 }
///     })
///     .collect();
/// let cup = SceneObject { name: "cup".try_into().unwrap(), kind: "cup".try_into().unwrap(),
///     pose: Pose { position: [0.6, 0.0, 0.05], orientation: [1.0, 0.0, 0.0, 0.0] },
///     radius: 0.04, d_max: None, d_blend: None };
/// let mut program = Program::<256, 4, 8>::new();
/// learn(&demo, &[cup], &LearnConfig::default(), &mut program).unwrap();
/// assert_eq!(program.segments().len(), 3); // start, transfer, cup
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Program<const N: usize, const M: usize, const S: usize> {
    frames: Vec<Frame, M>,
    samples: Vec<StoredSample, N>,
    segments: Vec<Segment, S>,
    has_gripper: bool,
    up: [f32; 3],
    demo_motion: MotionStats,
}

/// Bytes of RAM per frame slot.
pub const BYTES_PER_FRAME: usize = core::mem::size_of::<Frame>();
/// Bytes of RAM per segment slot.
pub const BYTES_PER_SEGMENT: usize = core::mem::size_of::<Segment>();
/// Fixed bytes of a program beyond its slots (lengths, flags, `up`).
pub const PROGRAM_OVERHEAD: usize = 64;
const _: () = assert!(BYTES_PER_FRAME == 72);
const _: () = assert!(BYTES_PER_SEGMENT == 20);
const _: () = assert!(
    core::mem::size_of::<Program<2000, 8, 32>>()
        <= 2000 * BYTES_PER_SAMPLE
            + 8 * BYTES_PER_FRAME
            + 32 * BYTES_PER_SEGMENT
            + PROGRAM_OVERHEAD
);
const _: () = assert!(
    core::mem::size_of::<Program<1, 1, 1>>()
        <= BYTES_PER_SAMPLE + BYTES_PER_FRAME + BYTES_PER_SEGMENT + PROGRAM_OVERHEAD
);

impl<const N: usize, const M: usize, const S: usize> Default for Program<N, M, S> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize, const M: usize, const S: usize> Program<N, M, S> {
    /// An empty program (no samples); fill it with [`learn`].
    pub const fn new() -> Self {
        Program {
            frames: Vec::new(),
            samples: Vec::new(),
            segments: Vec::new(),
            has_gripper: false,
            up: [0.0, 0.0, 1.0],
            demo_motion: MotionStats {
                peak_speed: 0.0,
                peak_angular_speed: 0.0,
                peak_acceleration: 0.0,
                peak_angular_acceleration: 0.0,
            },
        }
    }

    /// Empties the program in place (no stack temporary of the program's size).
    pub fn clear(&mut self) {
        self.frames.clear();
        self.samples.clear();
        self.segments.clear();
        self.has_gripper = false;
        self.up = [0.0, 0.0, 1.0];
        self.demo_motion = MotionStats::default();
    }

    /// The frames; `frames()[0]` is `f_0`, the start.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// The stored samples.
    pub fn samples(&self) -> &[StoredSample] {
        &self.samples
    }

    /// The segments in time order; together they cover every sample exactly once.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// Whether the demonstration carried a gripper channel.
    pub fn has_gripper(&self) -> bool {
        self.has_gripper
    }

    /// Marks the gripper channel as present (the host knows it from the file).
    pub fn set_has_gripper(&mut self, has_gripper: bool) {
        self.has_gripper = has_gripper;
    }

    /// Up direction used for transfer frames.
    pub fn up(&self) -> [f32; 3] {
        self.up
    }

    /// Peak speeds and accelerations of the demonstration (at its own samples).
    pub fn demo_motion(&self) -> MotionStats {
        self.demo_motion
    }

    /// Duration from the first to the last sample, seconds (0 when empty).
    pub fn duration(&self) -> f32 {
        match (self.samples.first(), self.samples.last()) {
            (Some(a), Some(b)) => b.sample.t - a.sample.t,
            _ => 0.0,
        }
    }

    /// Checks the invariants a program decoded from bytes must satisfy before use:
    /// frames valid, segments tile `0..n` in order with valid frame indices, samples
    /// finite with increasing times and the right segment index. O(n).
    pub fn validate(&self) -> Result<(), Error> {
        if self.samples.is_empty() || self.frames.is_empty() {
            return Err(Error::CorruptProgram { at: 0 });
        }
        for (i, frame) in self.frames.iter().enumerate() {
            let thresholds_ok = frame.d_max.is_finite()
                && frame.d_blend.is_finite()
                && frame.radius.is_finite()
                && frame.d_max >= 0.0
                && frame.d_blend >= frame.d_max;
            if frame.pose.check().is_err() || !thresholds_ok {
                return Err(Error::CorruptProgram { at: i });
            }
        }
        let frame_ok = |f: u8| usize::from(f) < self.frames.len();
        let mut next_first: u32 = 0;
        for (k, seg) in self.segments.iter().enumerate() {
            let kind_ok = match seg.kind {
                SegmentKind::Object { frame } => frame_ok(frame),
                SegmentKind::Transfer { from, to } => {
                    // A transfer needs a segment on each side (its window starts and ends there).
                    frame_ok(from)
                        && frame_ok(to)
                        && from != to
                        && seg.first > 0
                        && k.saturating_add(1) < self.segments.len()
                }
            };
            let reach_ok = match seg.kind {
                SegmentKind::Object { .. } => {
                    seg.reach_first == seg.first && seg.reach_last == seg.last
                }
                SegmentKind::Transfer { .. } => {
                    seg.reach_first <= seg.first
                        && seg.reach_last >= seg.last
                        && usize::try_from(seg.reach_last).is_ok_and(|r| r < self.samples.len())
                }
            };
            if !kind_ok || !reach_ok || seg.first != next_first || seg.last < seg.first {
                return Err(Error::CorruptProgram { at: k });
            }
            next_first = seg.last.saturating_add(1);
        }
        if usize::try_from(next_first).ok() != Some(self.samples.len()) {
            return Err(Error::CorruptProgram {
                at: self.segments.len(),
            });
        }
        let mut previous_t = f32::NEG_INFINITY;
        for (j, stored) in self.samples.iter().enumerate() {
            let s = &stored.sample;
            let segment_ok = self
                .segment_of_index(j)
                .is_some_and(|k| usize::from(stored.segment) == k);
            let blend_ok = stored.blend_frame == NO_FRAME
                || (frame_ok(stored.blend_frame) && (0.0..=1.0).contains(&stored.blend_d_norm));
            let sample_ok = s.t.is_finite()
                && s.t > previous_t
                && s.gripper.is_finite()
                && s.pose.check().is_ok();
            if !(sample_ok && segment_ok && blend_ok) {
                return Err(Error::CorruptProgram { at: j });
            }
            previous_t = s.t;
        }
        Ok(())
    }

    /// Decodes a program from its postcard encoding (what `postcard::to_slice` of a
    /// `Program` writes) into `self`, element by element: unlike
    /// `postcard::from_bytes`, which returns the program by value, this needs no
    /// stack temporary of the program's size, which a controller could not afford.
    /// Returns the bytes used. On error `self` is left empty. Call
    /// [`Program::validate`] before use, as for any program from outside.
    ///
    /// ```
    /// use teachonce_core::Program;
    /// let program = Program::<16, 2, 4>::new();
    /// let mut buf = [0u8; 64];
    /// let bytes = postcard::to_slice(&program, &mut buf).unwrap();
    /// let mut decoded = Program::<16, 2, 4>::new();
    /// assert_eq!(decoded.decode_in_place(bytes), Ok(bytes.len()));
    /// assert_eq!(decoded, program);
    /// ```
    pub fn decode_in_place(&mut self, bytes: &[u8]) -> Result<usize, Error> {
        self.clear();
        let mut rest = bytes;
        let result = self.decode_fields(&mut rest);
        if result.is_err() {
            self.clear();
        }
        result.map(|()| bytes.len().saturating_sub(rest.len()))
    }

    fn decode_fields(&mut self, rest: &mut &[u8]) -> Result<(), Error> {
        // The field order of the struct, which is what serde's derive writes.
        decode_seq(rest, &mut self.frames, Error::TooManyFrames { capacity: M })?;
        decode_seq(
            rest,
            &mut self.samples,
            Error::TooManySamples { capacity: N },
        )?;
        decode_seq(
            rest,
            &mut self.segments,
            Error::TooManySegments { capacity: S },
        )?;
        self.has_gripper = take(rest)?;
        self.up = take(rest)?;
        self.demo_motion = take(rest)?;
        Ok(())
    }

    fn segment_of_index(&self, j: usize) -> Option<usize> {
        let j = u32::try_from(j).ok()?;
        self.segments
            .iter()
            .position(|seg| seg.first <= j && j <= seg.last)
    }
}

/// One postcard value off the front of `rest`.
fn take<'a, T: Deserialize<'a>>(rest: &mut &'a [u8]) -> Result<T, Error> {
    let (value, tail) =
        postcard::take_from_bytes(rest).map_err(|_| Error::CorruptProgram { at: 0 })?;
    *rest = tail;
    Ok(value)
}

/// A postcard sequence (varint length, then the elements) pushed into `out`.
fn decode_seq<'a, T: Deserialize<'a>, const C: usize>(
    rest: &mut &'a [u8],
    out: &mut Vec<T, C>,
    full: Error,
) -> Result<(), Error> {
    let len: usize = take(rest)?;
    if len > C {
        return Err(full);
    }
    for _ in 0..len {
        let value = take(rest)?;
        out.push(value).map_err(|_| full)?;
    }
    Ok(())
}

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
    check_demo(demo)?;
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
    derive_blend(distance, program)?;
    derive_reach(config.core_scale, program)?;
    let mut meter = MotionMeter::new();
    for s in demo {
        meter.push(s.t, &s.pose);
    }
    program.demo_motion = meter.stats();
    Ok(())
}

pub(crate) fn check_demo(demo: &[DemoSample]) -> Result<(), Error> {
    if demo.is_empty() {
        return Err(Error::EmptyDemonstration);
    }
    let mut previous_t = f32::NEG_INFINITY;
    for (sample, s) in demo.iter().enumerate() {
        if !s.t.is_finite() {
            return Err(Error::BadTime { sample });
        }
        if s.t <= previous_t {
            return Err(Error::TimeNotIncreasing { sample });
        }
        s.pose
            .check()
            .map_err(|fault| Error::BadSamplePose { sample, fault })?;
        if !s.gripper.is_finite() {
            return Err(Error::BadToolValue { sample });
        }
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
            let half = 0.5 * (fa.pose.point() - fb.pose.point()).norm();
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

/// The nearest frame of a sample and its distance; ties go to the lowest index so
/// that every run is reproducible.
fn nearest<D: Distance>(
    frames: &[Frame],
    distance: &D,
    sample_index: usize,
    sample: &DemoSample,
) -> Result<(usize, f32), Error> {
    let mut best: Option<(usize, f32)> = None;
    for (frame, f) in frames.iter().enumerate() {
        let d = distance.distance(f, sample);
        if !(d.is_finite() && d >= 0.0) {
            return Err(Error::BadDistance {
                sample: sample_index,
                frame,
            });
        }
        if best.is_none_or(|(_, bd)| d < bd) {
            best = Some((frame, d));
        }
    }
    best.ok_or(Error::CorruptProgram { at: 0 })
}

/// Pass 1, the matrix `U`: pushes the samples, with `segment` temporarily holding
/// the assigned frame (or `NO_FRAME`). `u_ij = 1` iff `f_i` is the nearest frame and
/// `dist < d_max` of that frame.
fn assign<D: Distance, const N: usize, const M: usize, const S: usize>(
    demo: &[DemoSample],
    distance: &D,
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    for (j, sample) in demo.iter().enumerate() {
        let (frame, d) = nearest(&program.frames, distance, j, sample)?;
        let within = program.frames.get(frame).is_some_and(|f| d < f.d_max);
        let assigned = if within {
            u16::try_from(frame).map_err(|_| Error::TooManyFrames { capacity: M })?
        } else {
            u16::from(NO_FRAME)
        };
        program
            .samples
            .push(StoredSample {
                sample: *sample,
                segment: assigned,
                blend_frame: NO_FRAME,
                blend_d_norm: 0.0,
            })
            .map_err(|_| Error::TooManySamples { capacity: N })?;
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
        let here = program.samples.get(j).and_then(assigned_frame);
        let (kind, end) = match here {
            Some(frame) => (SegmentKind::Object { frame }, j.saturating_add(1)),
            None => {
                let end = (j..n)
                    .find(|&k| program.samples.get(k).and_then(assigned_frame).is_some())
                    .unwrap_or(n);
                let next = program.samples.get(end).and_then(assigned_frame);
                let kind = match (previous, next) {
                    (Some(p), Some(s)) if p != s => SegmentKind::Transfer { from: p, to: s },
                    (Some(frame), _) | (None, Some(frame)) => SegmentKind::Object { frame },
                    (None, None) => SegmentKind::Object { frame: 0 },
                };
                (kind, end)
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
    for stored in program.samples.iter_mut().take(end).skip(first) {
        stored.segment = index;
    }
    Ok(())
}

/// Pass 3, per transfer sample: its blend band, measured in the demonstration, to
/// the nearest frame.
fn derive_blend<D: Distance, const N: usize, const M: usize, const S: usize>(
    distance: &D,
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    for seg in program.segments.iter() {
        if !matches!(seg.kind, SegmentKind::Transfer { .. }) {
            continue;
        }
        for j in seg.first as usize..=seg.last as usize {
            let bad = Error::CorruptProgram { at: j };
            let sample = program.samples.get(j).ok_or(bad)?.sample;
            let (frame, d) = nearest(&program.frames, distance, j, &sample)?;
            let f = program.frames.get(frame).ok_or(bad)?;
            let band = f.d_blend - f.d_max;
            let (blend_frame, blend_d_norm) = if d > f.d_max && d < f.d_blend && band > 0.0 {
                let frame =
                    u8::try_from(frame).map_err(|_| Error::TooManyFrames { capacity: M })?;
                (frame, ((d - f.d_max) / band).clamp(0.0, 1.0))
            } else {
                (NO_FRAME, 0.0)
            };
            let stored = program.samples.get_mut(j).ok_or(bad)?;
            stored.blend_frame = blend_frame;
            stored.blend_d_norm = blend_d_norm;
        }
    }
    Ok(())
}

/// Pass 4, per transfer: how far a widened window may reach into the neighbouring
/// object segments: up to the frame's core (`core_scale * radius` from its origin)
/// and, when the neighbour is shared with another transfer, up to its midpoint.
fn derive_reach<const N: usize, const M: usize, const S: usize>(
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
            match (
                program.frames.get(usize::from(frame)),
                program.samples.get(j as usize),
            ) {
                (Some(f), Some(s)) => {
                    (s.sample.pose.point() - f.pose.point()).norm() >= core_scale * f.radius
                }
                _ => false,
            }
        };
        let mut reach_first = seg.first;
        while reach_first > floor && outside(from, reach_first - 1) {
            reach_first -= 1;
        }
        let mut reach_last = seg.last;
        while reach_last < ceiling && outside(to, reach_last + 1) {
            reach_last += 1;
        }
        let seg = program.segments.get_mut(k).ok_or(bad)?;
        seg.reach_first = reach_first;
        seg.reach_last = reach_last;
    }
    Ok(())
}
