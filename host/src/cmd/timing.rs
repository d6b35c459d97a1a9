//! The time-scaling options of `adapt` and `inspect`.

use teachonce_core::TimeLimits;

use crate::pipeline::{Scaling, DEFAULT_CONTROL_RATE_HZ};

/// Time scaling: on by default, within the demonstration's own peaks (a farther
/// target takes longer, never faster); each `--max-*` caps its peak (the lesser
/// applies, the device's rule).
#[derive(clap::Args, Debug, Clone)]
pub struct TimingArgs {
    /// Keep the demonstrated timing (no time scaling).
    #[arg(long, conflicts_with_all = ["max_speed", "max_acceleration", "max_angular_speed", "max_angular_acceleration"])]
    pub no_time_scaling: bool,
    /// Cap of the tool speed, m/s (the device's default limit: 1.5).
    #[arg(long, allow_negative_numbers = true)]
    pub max_speed: Option<f32>,
    /// Cap of the tool acceleration, m/s^2 (the device's default limit: 50).
    #[arg(long, allow_negative_numbers = true)]
    pub max_acceleration: Option<f32>,
    /// Cap of the tool's angular speed, rad/s.
    #[arg(long, allow_negative_numbers = true)]
    pub max_angular_speed: Option<f32>,
    /// Cap of the tool's angular acceleration, rad/s^2.
    #[arg(long, allow_negative_numbers = true)]
    pub max_angular_acceleration: Option<f32>,
    /// Control rate the scaling plans at, Hz (the device's default).
    #[arg(long, default_value_t = DEFAULT_CONTROL_RATE_HZ, allow_negative_numbers = true)]
    pub control_rate: f32,
}

impl TimingArgs {
    /// `None` with `--no-time-scaling`.
    pub fn scaling(&self) -> Option<Scaling> {
        let cap = |v: Option<f32>| v.unwrap_or(f32::INFINITY);
        (!self.no_time_scaling).then_some(Scaling {
            caps: TimeLimits {
                max_speed: cap(self.max_speed),
                max_acceleration: cap(self.max_acceleration),
                max_angular_speed: cap(self.max_angular_speed),
                max_angular_acceleration: cap(self.max_angular_acceleration),
            },
            control_rate_hz: self.control_rate,
        })
    }
}
