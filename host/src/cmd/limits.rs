//! `teachonce limits`: a device's limits; with values given, sets them (on a keyed
//! device only with `--key`).

use teachonce_core::wire::{Limits, Reply, Request};

use crate::client::{connect, LinkArgs, Session, Transport};
use crate::error::{CliError, CliResult};
use crate::robot::{RobotProfile, DEFAULT_LIMIT_SCALE};

/// Arguments of `teachonce limits`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The link to the device.
    #[command(flatten)]
    pub link: LinkArgs,
    /// Largest tool speed, m/s (0.01..=10).
    #[arg(long)]
    pub max_speed: Option<f32>,
    /// Largest tool acceleration, m/s^2 (0.1..=1000).
    #[arg(long)]
    pub max_acceleration: Option<f32>,
    /// Largest angular tool speed, rad/s (0.01..=50).
    #[arg(long)]
    pub max_angular_speed: Option<f32>,
    /// Largest angular tool acceleration, rad/s^2 (0.1..=5000).
    #[arg(long)]
    pub max_angular_acceleration: Option<f32>,
    /// Largest tool jerk, m/s^3 (100..=1e7; the device's jerk filter keeps it).
    #[arg(long)]
    pub max_jerk: Option<f32>,
    /// Largest angular tool jerk, rad/s^3 (100..=1e8).
    #[arg(long)]
    pub max_angular_jerk: Option<f32>,
    /// Set the six Cartesian limits to this arm's published ones times
    /// --limit-scale (`teachonce robots` lists them); a --max-* given as well wins.
    #[arg(long, value_parser = super::timing::robot_profile)]
    pub robot: Option<RobotProfile>,
    /// Share of the robot profile's limits to set.
    #[arg(long, default_value_t = DEFAULT_LIMIT_SCALE, requires = "robot")]
    pub limit_scale: f32,
}

/// `limits` with the six Cartesian ones of `profile` times `scale`.
pub fn with_robot(limits: Limits, profile: &RobotProfile, scale: f32) -> Limits {
    let l = profile.planning_limits(scale);
    Limits {
        max_speed: l.max_speed,
        max_acceleration: l.max_acceleration,
        max_jerk: l.max_jerk,
        max_angular_speed: l.max_angular_speed,
        max_angular_acceleration: l.max_angular_acceleration,
        max_angular_jerk: l.max_angular_jerk,
        ..limits
    }
}

/// The device's limits.
pub fn get_limits<T: Transport>(session: &mut Session<T>) -> CliResult<Limits> {
    let place = session.transport.describe();
    match session
        .call(Request::GetLimits)
        .map_err(CliError::from_display)?
    {
        Reply::Limits(l) => Ok(l),
        other => Err(CliError(format!(
            "{place}: unexpected reply to get-limits: {other:?}"
        ))),
    }
}

/// Sets the device's limits and reads them back.
pub fn set_limits<T: Transport>(session: &mut Session<T>, limits: Limits) -> CliResult<Limits> {
    // The device refuses them too; said here before anything is sent.
    limits
        .validate()
        .map_err(|fault| CliError(format!("{fault}; fix: {}", crate::client::LIMITS_FIX)))?;
    session
        .call(Request::SetLimits(limits))
        .map_err(CliError::from_display)?;
    get_limits(session)
}

/// One line: the limits and their units.
pub fn describe(limits: &Limits) -> String {
    let ([x0, y0, z0], [x1, y1, z1]) = (limits.workspace_min, limits.workspace_max);
    format!(
        "speed {} m/s, acceleration {} m/s^2, jerk {} m/s^3, angular speed {} rad/s, angular acceleration {} rad/s^2, angular jerk {} rad/s^3, workspace [{x0}, {y0}, {z0}]..[{x1}, {y1}, {z1}] m, gripper {}..{} m",
        limits.max_speed,
        limits.max_acceleration,
        limits.max_jerk,
        limits.max_angular_speed,
        limits.max_angular_acceleration,
        limits.max_angular_jerk,
        limits.gripper_min,
        limits.gripper_max
    )
}

/// `teachonce limits`.
pub fn run(args: &Args) -> CliResult<()> {
    let mut session = connect(&args.link)?;
    let place = session.transport.describe();
    let mut limits: Limits = get_limits(&mut session)?;
    let mut set = false;
    if let Some(profile) = &args.robot {
        limits = with_robot(limits, profile, args.limit_scale);
        set = true;
    }
    let changes = [
        (args.max_speed, &mut limits.max_speed),
        (args.max_acceleration, &mut limits.max_acceleration),
        (args.max_jerk, &mut limits.max_jerk),
        (args.max_angular_speed, &mut limits.max_angular_speed),
        (
            args.max_angular_acceleration,
            &mut limits.max_angular_acceleration,
        ),
        (args.max_angular_jerk, &mut limits.max_angular_jerk),
    ];
    for (value, field) in changes {
        if let Some(v) = value {
            *field = v;
            set = true;
        }
    }
    if set {
        limits = set_limits(&mut session, limits)?;
    }
    println!(
        "{place}{}: {}",
        if set { " (set)" } else { "" },
        describe(&limits)
    );
    Ok(())
}
