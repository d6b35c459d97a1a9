//! The one error type of the core. Every variant names its culprit.

use crate::method::pose::PoseFault;

/// What went wrong, and where. Indices are 0-based: `sample` indexes the
/// demonstration, `frame` the program's frames (`0` = the start frame `f_0`,
/// `i >= 1` = object `i - 1` of the learning scene), `object` the objects of the
/// scene passed to the call, `segment` the program's segments.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// The demonstration has no samples.
    EmptyDemonstration,
    /// More samples than the program's capacity `N`.
    TooManySamples {
        /// The capacity that was exceeded.
        capacity: usize,
    },
    /// More frames (start + objects) than the program's capacity `M`.
    TooManyFrames {
        /// The capacity that was exceeded.
        capacity: usize,
    },
    /// More segments than the program's capacity `S`.
    TooManySegments {
        /// The capacity that was exceeded.
        capacity: usize,
    },
    /// A caller-provided output buffer is too short.
    OutputTooSmall {
        /// How many entries are needed.
        needed: usize,
    },
    /// A demonstration sample's time is not finite.
    BadTime {
        /// Sample index.
        sample: usize,
    },
    /// A sample's time is not strictly greater than the previous one.
    TimeNotIncreasing {
        /// Sample index.
        sample: usize,
    },
    /// The time from the previous sample is below `MIN_SAMPLE_STEP` (no recorder
    /// samples that fast; speeds would be meaningless) or above `MAX_SAMPLE_STEP`
    /// (a clock jump, not a pause).
    TimeStepOutOfRange {
        /// Sample index.
        sample: usize,
        /// Seconds since the previous sample.
        step: f32,
    },
    /// A demonstration sample's pose is not finite or its quaternion is not unit.
    BadSamplePose {
        /// Sample index.
        sample: usize,
        /// What is wrong.
        fault: PoseFault,
    },
    /// A tool-operation value (gripper) is not finite.
    BadToolValue {
        /// Sample index.
        sample: usize,
    },
    /// An object's pose is not finite or its quaternion is not unit.
    BadObjectPose {
        /// Index in the scene passed to the call.
        object: usize,
        /// What is wrong.
        fault: PoseFault,
    },
    /// The robot's start pose in the new scene is not finite or not unit.
    BadStartPose {
        /// What is wrong.
        fault: PoseFault,
    },
    /// An object radius, `d_max` or `d_blend` is negative, not finite, or
    /// `d_blend < d_max`.
    BadThreshold {
        /// Frame index.
        frame: usize,
    },
    /// The rules give `d_max = 0` (all objects have radius 0): nothing could ever be
    /// assigned to an object. Give objects a radius or set `d_max`.
    ZeroThreshold {
        /// Frame index.
        frame: usize,
    },
    /// Two frames have the same origin, so `o_min = 0` or a transfer has no direction.
    CoincidentFrames {
        /// First frame index.
        a: usize,
        /// Second frame index.
        b: usize,
    },
    /// A custom distance function returned a negative or non-finite value.
    BadDistance {
        /// Sample index.
        sample: usize,
        /// Frame index.
        frame: usize,
    },
    /// The new scene has no object for a frame of the program.
    MissingObject {
        /// Frame index.
        frame: usize,
    },
    /// An object of the new scene has a kind the program does not know.
    UnknownObjectKind {
        /// Index in the scene passed to the call.
        object: usize,
    },
    /// A setting of the call is out of range: `up` is zero or not finite, or
    /// `core_scale` is negative or not finite.
    BadConfig,
    /// The requested output rate is not finite and positive.
    BadRate,
    /// A sample index past the end of the program.
    SampleOutOfRange {
        /// The index asked for.
        index: usize,
    },
    /// A program (e.g. decoded from bytes) breaks an invariant: a segment that does
    /// not tile the samples, a frame index out of range, or a non-finite value.
    CorruptProgram {
        /// The segment (or sample, for sample-level faults) at fault.
        at: usize,
    },
    /// A stored sample is not on the compact encoding's grids (the program was not
    /// quantised), so encoding it would lose bits.
    NotOnGrid {
        /// Sample index.
        sample: usize,
    },
    /// The compact encoding's bytes of a sample do not decode (truncated, an
    /// overflowing value or an unknown tag).
    UndecodableSample {
        /// Sample index.
        sample: usize,
    },
    /// A conditioning setting is out of range: a tolerance negative or not finite,
    /// more than `MAX_SMOOTHING_ITERATIONS` iterations, `max_gap` not positive.
    BadConditionConfig {
        /// The setting's field name in `ConditionConfig`.
        setting: &'static str,
    },
    /// More behaviors than the executive's (or the selection's) capacity `B`.
    TooManyBehaviors {
        /// The capacity that was exceeded.
        capacity: usize,
    },
    /// A behavior id the executive does not have.
    UnknownBehavior {
        /// The id asked for.
        index: usize,
    },
    /// The behavior is requested, running or holds an object: cancel it first.
    BehaviorBusy {
        /// Its id.
        index: usize,
    },
}

impl core::fmt::Display for Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Error::EmptyDemonstration => write!(f, "the demonstration has no samples"),
            Error::TooManySamples { capacity } => {
                write!(f, "more than {capacity} samples (the program's capacity)")
            }
            Error::TooManyFrames { capacity } => {
                write!(f, "more than {capacity} frames (start + objects; the capacity)")
            }
            Error::TooManySegments { capacity } => {
                write!(f, "more than {capacity} segments (the program's capacity)")
            }
            Error::OutputTooSmall { needed } => {
                write!(f, "output buffer too small: {needed} entries needed")
            }
            Error::BadTime { sample } => write!(f, "sample {sample}: time is not finite"),
            Error::TimeNotIncreasing { sample } => {
                write!(f, "sample {sample}: time is not greater than the previous sample's")
            }
            Error::TimeStepOutOfRange { sample, step } => write!(
                f,
                "sample {sample}: {step} s after the previous sample, outside {} to {} s",
                crate::method::learn::MIN_SAMPLE_STEP,
                crate::method::learn::MAX_SAMPLE_STEP
            ),
            Error::BadSamplePose { sample, fault } => {
                write!(f, "sample {sample}: {}", fault_text(*fault))
            }
            Error::BadToolValue { sample } => {
                write!(f, "sample {sample}: gripper value is not finite")
            }
            Error::BadObjectPose { object, fault } => {
                write!(f, "object {object}: {}", fault_text(*fault))
            }
            Error::BadStartPose { fault } => write!(f, "start pose: {}", fault_text(*fault)),
            Error::BadThreshold { frame } => write!(
                f,
                "frame {frame}: radius, d_max or d_blend is negative or not finite, or d_blend < d_max"
            ),
            Error::ZeroThreshold { frame } => write!(
                f,
                "frame {frame}: d_max is 0 (objects without radius); give objects a radius or set d_max"
            ),
            Error::CoincidentFrames { a, b } => {
                write!(f, "frames {a} and {b} have the same origin")
            }
            Error::BadDistance { sample, frame } => write!(
                f,
                "distance of sample {sample} to frame {frame} is negative or not finite"
            ),
            Error::MissingObject { frame } => {
                write!(f, "the scene has no object for frame {frame}")
            }
            Error::UnknownObjectKind { object } => {
                write!(f, "object {object} has a kind the program does not use")
            }
            Error::BadRate => write!(f, "the output rate must be finite and positive"),
            Error::BadConfig => write!(
                f,
                "bad setting: `up` must be finite and non-zero, `core_scale` finite and >= 0"
            ),
            Error::SampleOutOfRange { index } => write!(f, "sample {index} is past the end"),
            Error::CorruptProgram { at } => write!(f, "the program is inconsistent at {at}"),
            Error::NotOnGrid { sample } => write!(
                f,
                "sample {sample} is not on the compact encoding's grid (the program was not quantised)"
            ),
            Error::UndecodableSample { sample } => {
                write!(f, "the bytes of sample {sample} do not decode")
            }
            Error::BadConditionConfig { setting } => {
                write!(f, "conditioning setting `{setting}` is out of range")
            }
            Error::TooManyBehaviors { capacity } => {
                write!(f, "more than {capacity} behaviors (the capacity)")
            }
            Error::UnknownBehavior { index } => write!(f, "no behavior {index}"),
            Error::BehaviorBusy { index } => {
                write!(f, "behavior {index} is requested or busy; cancel it first")
            }
        }
    }
}

fn fault_text(fault: PoseFault) -> &'static str {
    match fault {
        PoseFault::NonFinite => "pose has a NaN or infinite component",
        PoseFault::NotUnit => "quaternion is zero or not of unit length",
        PoseFault::OutOfRange => "a coordinate is beyond 10 km (MAX_COORDINATE)",
    }
}
