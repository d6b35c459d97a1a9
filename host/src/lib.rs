//! The `teachonce` command-line tool as a library: the host (std) side of
//! teachonce around the `no_std` core.
//!
//! Layers, from the outside in: [`cmd`] (one module per subcommand) uses
//! [`pipeline`] (files to the core and back), which uses [`format`](mod@format) (the files),
//! [`convert`] (f64 file types to the core's f32 types) and [`explain`] (core
//! errors as one-line messages). [`client`] talks to a device over a link
//! ([`rows`]: a run's telemetry, lost rows fetched again);
//! [`generate`] makes the generated demonstrations; [`svg`] and [`metrics`]
//! serve `plot` and `eval`; [`plausibility`] finds inputs that parse but are
//! probably wrong (millimetres, swapped columns, a scene of another recording).
#![deny(unsafe_code)]

pub mod atomic;
pub mod bag;
pub mod behaviors;
pub mod client;
pub mod cmd;
pub mod convert;
pub mod error;
pub mod explain;
pub mod format;
pub mod generate;
pub mod metrics;
pub mod pipeline;
pub mod plausibility;
pub mod robot;
pub mod rows;
pub mod svg;
pub mod tf;
