//! The time-scaling options of `adapt`, `inspect` and `plot`.

use teachonce_core::TimeLimits;

use crate::pipeline::{Scaling, DEFAULT_CONTROL_RATE_HZ};
use crate::robot::{self, RobotProfile, DEFAULT_LIMIT_SCALE};

/// `--robot NAME`: a built-in profile.
pub fn robot_profile(name: &str) -> Result<RobotProfile, String> {
    robot::profile(name).ok_or_else(|| {
        format!(
            "no robot profile `{name}`; fix: one of {} (`teachonce robots` lists them)",
            robot::names()
        )
    })
}

/// Time scaling: on by default, within the demonstration's own peaks (a farther
/// target takes longer, never faster); each `--max-*` caps its peak (the lesser
/// applies, the device's rule); `--robot` caps them by an arm's published limits.
#[derive(clap::Args, Debug, Clone)]
pub struct TimingArgs {
    /// Keep the demonstrated timing (no time scaling).
    #[arg(long, conflicts_with_all = ["max_speed", "max_acceleration", "max_angular_speed", "max_angular_acceleration", "max_jerk", "max_angular_jerk", "robot"])]
    pub no_time_scaling: bool,
    /// Plan within this arm's published Cartesian limits (times --limit-scale) and,
    /// for `adapt`, check the result in joint space (`teachonce robots` lists them:
    /// panda, fr3, iiwa14, ur5e).
    #[arg(long, value_parser = robot_profile)]
    pub robot: Option<RobotProfile>,
    /// Share of the robot profile's limits to plan within.
    #[arg(long, default_value_t = DEFAULT_LIMIT_SCALE, requires = "robot")]
    pub limit_scale: f32,
    /// Cap of the tool speed, m/s (the device's default limit: 1.5).
    #[arg(long, allow_negative_numbers = true)]
    pub max_speed: Option<f32>,
    /// Cap of the tool acceleration, m/s^2 (the device's default limit: 50).
    #[arg(long, allow_negative_numbers = true)]
    pub max_acceleration: Option<f32>,
    /// Cap of the tool jerk, m/s^3 (kept by a moving average behind the time scaling).
    #[arg(long, allow_negative_numbers = true)]
    pub max_jerk: Option<f32>,
    /// Cap of the tool's angular speed, rad/s.
    #[arg(long, allow_negative_numbers = true)]
    pub max_angular_speed: Option<f32>,
    /// Cap of the tool's angular acceleration, rad/s^2.
    #[arg(long, allow_negative_numbers = true)]
    pub max_angular_acceleration: Option<f32>,
    /// Cap of the tool's angular jerk, rad/s^3.
    #[arg(long, allow_negative_numbers = true)]
    pub max_angular_jerk: Option<f32>,
    /// Control rate the scaling plans at, Hz (the device's default).
    #[arg(long, default_value_t = DEFAULT_CONTROL_RATE_HZ, allow_negative_numbers = true)]
    pub control_rate: f32,
}

impl TimingArgs {
    /// `None` with `--no-time-scaling`.
    pub fn scaling(&self) -> Option<Scaling> {
        let cap = |v: Option<f32>| v.unwrap_or(f32::INFINITY);
        let given = TimeLimits {
            max_speed: cap(self.max_speed),
            max_acceleration: cap(self.max_acceleration),
            max_angular_speed: cap(self.max_angular_speed),
            max_angular_acceleration: cap(self.max_angular_acceleration),
            max_jerk: cap(self.max_jerk),
            max_angular_jerk: cap(self.max_angular_jerk),
            blend_time: 0.0,
        };
        let caps = match &self.robot {
            Some(profile) => given.capped_by(&profile.planning_limits(self.limit_scale)),
            None => given,
        };
        (!self.no_time_scaling).then_some(Scaling {
            caps,
            control_rate_hz: self.control_rate,
            robot: self.robot,
        })
    }
}
