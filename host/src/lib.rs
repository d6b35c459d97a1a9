//! Host-side (std) file formats of teachonce: demonstration CSV, scene JSON,
//! the program file container, SVG plots, and atomic file writes.

pub mod atomic;
pub mod bridge;
pub mod commands;
pub mod container;
pub mod demo_csv;
pub mod device;
pub mod eval;
pub mod metrics;
pub mod plot;
pub mod quickstart;
pub mod scene;
pub mod series;
pub mod svg;
pub mod synth;
