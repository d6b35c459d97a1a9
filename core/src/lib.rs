//! # teachonce-core
//!
//! One-shot programming by demonstration (Bayreuth's "adapting motion segments"
//! method) for an arm-side controller: `no_std`, no allocation, no panics, fixed
//! capacities, no I/O and no clock.
//!
//! Conventions: metres, seconds, radians; poses are `x, y, z` plus a unit quaternion
//! `w, x, y, z` (scalar first); all poses are in the world (robot base) frame, named
//! `child2parent` (`tool2world`, `object2world`); gravity is `-up`, `up = +z` unless
//! configured.
//!
//! Flow: [`learn`] a [`Program`] from one demonstration and its scene objects, then
//! [`adapt`] it to a new start pose and objects and read the result sample by sample
//! ([`Adapted::sample`]), resampled ([`Adapted::resample_into`]) or as a stream at
//! the control rate ([`Adapted::setpoint_at`]).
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
mod motion;
mod pose;
mod program;
mod reproduce;
mod transfer;

pub mod behavior;
pub mod can;
pub mod checksum;
pub mod device;
pub mod link;
pub mod serial;
pub mod wire;

pub use error::Error;
pub use motion::{MotionMeter, MotionStats};
pub use pose::{
    interpolate, rotation_between, slerp_short, Pose, PoseFault, MAX_COORDINATE, UNIT_TOLERANCE,
};
pub use program::{
    learn, learn_with, DemoSample, Distance, Euclidean, Frame, LearnConfig, Name, Program,
    SceneObject, Segment, SegmentKind, StoredSample, BYTES_PER_FRAME, BYTES_PER_SAMPLE,
    BYTES_PER_SEGMENT, NO_FRAME, PROGRAM_OVERHEAD,
};
pub use reproduce::{
    adapt, grid_time, AdaptConfig, AdaptReport, Adaptation, Adapted, BlendShape, Cursor, Mapping,
    Setpoint, TransferModel, TransferWindow, ADAPTATION_OVERHEAD, BYTES_PER_FRAME_MAP,
    BYTES_PER_SEGMENT_MAP,
};
pub use transfer::{transfer_frame, TransferFrame, MIN_STRETCH_LENGTH};
