//! The method (the paper's "adapting motion segments"): geometry ([`pose`]), learning
//! a program from one demonstration by segmentation ([`program`], [`learn`]), the
//! frame transfer ([`transfer`]), the adaptation to a new scene ([`adapt`]), its
//! reproduction sample by sample or as a stream ([`reproduce`]), its time scaling
//! within the arm's limits ([`timescale`]) and its jerk limiting ([`smooth`]), motion metrics ([`motion`]) and the
//! conditioning of a recording before learning ([`condition`]). Needs no link
//! dependency: this is what `--no-default-features` builds.

pub mod adapt;
pub mod compact;
pub mod condition;
pub mod learn;
pub mod motion;
pub mod pose;
pub mod program;
pub mod reproduce;
pub mod smooth;
pub mod timescale;
pub mod transfer;
