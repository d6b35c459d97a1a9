#![doc = include_str!("../README.md")]
#![no_std]
#![deny(unsafe_code)]
#![deny(missing_docs)]
// `!(x > 0.0)` is how the core says "not positive, or NaN": intended throughout.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing,
        clippy::unreachable,
        clippy::todo,
        clippy::unimplemented
    )
)]

mod error;
pub mod math;
pub mod method;

pub mod behavior;
#[cfg(feature = "device")]
pub mod device;
#[cfg(feature = "link")]
pub mod link;

#[cfg(feature = "link")]
pub use link::{can, checksum, fec, serial, wire};

pub use error::Error;
pub use method::adapt::{
    adapt, AdaptConfig, AdaptReport, Adaptation, Adapted, BlendShape, StartMapping, TransferModel,
    TransferWindow, ADAPTATION_OVERHEAD, BYTES_PER_FRAME_MAP, BYTES_PER_SEGMENT_MAP,
};
pub use method::condition::{
    condition, ConditionConfig, ConditionReport, DEFAULT_MIN_STEP, MAX_SMOOTHING_ITERATIONS,
};
pub use method::learn::{learn, learn_with, MAX_SAMPLE_STEP, MIN_SAMPLE_STEP};
pub use method::motion::{MotionMeter, MotionStats, Speeds};
pub use method::pose::{
    interpolate, rotation_between, slerp_short, Pose, PoseFault, MAX_COORDINATE, UNIT_TOLERANCE,
};
pub use method::program::{
    DemoSample, Distance, Euclidean, Frame, LearnConfig, Name, Program, SceneObject, Segment,
    SegmentKind, StoredSample, BYTES_PER_FRAME, BYTES_PER_SAMPLE, BYTES_PER_SEGMENT, NAME_CAPACITY,
    NO_FRAME, PROGRAM_OVERHEAD,
};
pub use method::reproduce::{grid_time, Cursor, Mapping, Setpoint};
pub use method::timescale::{
    Limit, ScaleStatus, ScaledTick, TimeLimits, TimeScaleError, TimeScaler, LOOKAHEAD,
};
pub use method::transfer::{transfer_frame, TransferFrame, MIN_STRETCH_LENGTH};
