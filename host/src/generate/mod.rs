//! Generated demonstrations (documented as generated, never as human data): the
//! quickstart's pick-and-place and the paper's experiment series for `synth`.

pub mod pick_place;
pub(crate) mod plan;
pub mod series;
