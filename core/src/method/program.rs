//! A learned task: the [`Program`] (frames, stored samples, segments), its inputs
//! (demonstration samples, scene objects, learning settings) and its validation;
//! [`learn`](crate::learn) fills it.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use crate::math;
use crate::method::motion::MotionStats;
use crate::method::pose::Pose;
use crate::Error;

/// Object names and kinds: at most [`NAME_CAPACITY`] bytes of UTF-8 (16 bytes of RAM).
pub type Name = heapless::String<NAME_CAPACITY, u8>;
/// Bytes of UTF-8 a [`Name`] holds.
pub const NAME_CAPACITY: usize = 15;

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
pub const BYTES_PER_SAMPLE: usize = size_of::<StoredSample>();
const _: () = assert!(BYTES_PER_SAMPLE == 44);

/// A replaceable distance function `dist(f_i, t_j) >= 0` (the paper names spatial,
/// temporal and other ones).
pub trait Distance {
    /// Distance of sample `sample` to frame `frame`, in the unit of `d_max`.
    fn distance(&self, frame: &Frame, sample: &DemoSample) -> f32;

    /// What learning compares to find a sample's nearest frame: a strictly
    /// increasing function of [`Distance::distance`] that [`Distance::distance_of_key`]
    /// turns back into the distance, bit for bit. The default is the distance
    /// itself; [`Euclidean`] compares squared distances (no square root per frame).
    fn key(&self, frame: &Frame, sample: &DemoSample) -> f32 {
        self.distance(frame, sample)
    }

    /// The distance of a [`Distance::key`].
    fn distance_of_key(&self, key: f32) -> f32 {
        key
    }
}

/// The paper's spatial Euclidean distance between the tool position and the frame origin.
#[derive(Clone, Copy, Debug, Default)]
pub struct Euclidean;

impl Distance for Euclidean {
    fn distance(&self, frame: &Frame, sample: &DemoSample) -> f32 {
        self.distance_of_key(self.key(frame, sample))
    }

    /// The squared distance: orders frames as the distance does, except that two
    /// distances that round to the same `f32` are told apart by their squares.
    fn key(&self, frame: &Frame, sample: &DemoSample) -> f32 {
        (sample.pose.point() - frame.pose.point()).norm_squared()
    }

    /// `sqrt(key)`: nalgebra's `norm`, bit for bit.
    fn distance_of_key(&self, key: f32) -> f32 {
        math::sqrt(key)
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
    pub(crate) frames: Vec<Frame, M>,
    pub(crate) samples: Vec<StoredSample, N>,
    pub(crate) segments: Vec<Segment, S>,
    pub(crate) has_gripper: bool,
    pub(crate) up: [f32; 3],
    pub(crate) demo_motion: MotionStats,
}

/// Bytes of RAM per frame slot.
pub const BYTES_PER_FRAME: usize = size_of::<Frame>();
/// Bytes of RAM per segment slot.
pub const BYTES_PER_SEGMENT: usize = size_of::<Segment>();
/// Fixed bytes of a program beyond its slots (lengths, flags, `up`).
pub const PROGRAM_OVERHEAD: usize = 64;
const _: () = assert!(BYTES_PER_FRAME == 72);
const _: () = assert!(BYTES_PER_SEGMENT == 20);
const _: () = assert!(
    size_of::<Program<2000, 8, 32>>()
        <= 2000 * BYTES_PER_SAMPLE
            + 8 * BYTES_PER_FRAME
            + 32 * BYTES_PER_SEGMENT
            + PROGRAM_OVERHEAD
);
const _: () = assert!(
    size_of::<Program<1, 1, 1>>()
        <= BYTES_PER_SAMPLE + BYTES_PER_FRAME + BYTES_PER_SEGMENT + PROGRAM_OVERHEAD
);

impl<const N: usize, const M: usize, const S: usize> Default for Program<N, M, S> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize, const M: usize, const S: usize> Program<N, M, S> {
    /// An empty program (no samples); fill it with [`learn`](crate::learn).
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

    fn segment_of_index(&self, j: usize) -> Option<usize> {
        let j = u32::try_from(j).ok()?;
        self.segments
            .iter()
            .position(|seg| seg.first <= j && j <= seg.last)
    }
}

/// Decoding of the postcard encoding (feature `link`, which brings postcard).
#[cfg(feature = "link")]
impl<const N: usize, const M: usize, const S: usize> Program<N, M, S> {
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
}

/// One postcard value off the front of `rest`.
#[cfg(feature = "link")]
pub(crate) fn take<'a, T: Deserialize<'a>>(rest: &mut &'a [u8]) -> Result<T, Error> {
    let (value, tail) =
        postcard::take_from_bytes(rest).map_err(|_| Error::CorruptProgram { at: 0 })?;
    *rest = tail;
    Ok(value)
}

/// A postcard sequence (varint length, then the elements) pushed into `out`.
#[cfg(feature = "link")]
pub(crate) fn decode_seq<'a, T: Deserialize<'a>, const C: usize>(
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
