//! `teachonce limits`: a device's limits; with values given, sets them (on a keyed
//! device only with `--key`).

use teachonce_core::wire::{Limits, Reply, Request};

use crate::client::{connect, LinkArgs};
use crate::error::{CliError, CliResult};

/// Arguments of `teachonce limits`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The link to the device.
    #[command(flatten)]
    pub link: LinkArgs,
    /// Largest tool speed, m/s.
    #[arg(long)]
    pub max_speed: Option<f32>,
    /// Largest tool acceleration, m/s^2.
    #[arg(long)]
    pub max_acceleration: Option<f32>,
    /// Largest angular tool speed, rad/s.
    #[arg(long)]
    pub max_angular_speed: Option<f32>,
    /// Largest angular tool acceleration, rad/s^2.
    #[arg(long)]
    pub max_angular_acceleration: Option<f32>,
}

/// `teachonce limits`.
pub fn run(args: &Args) -> CliResult<()> {
    let mut session = connect(&args.link)?;
    let place = session.transport.describe();
    let get = |session: &mut crate::client::Session<_>| match session
        .call(Request::GetLimits)
        .map_err(CliError::from_display)?
    {
        Reply::Limits(l) => Ok(l),
        other => Err(CliError(format!(
            "{place}: unexpected reply to get-limits: {other:?}"
        ))),
    };
    let mut limits: Limits = get(&mut session)?;
    let changes = [
        (args.max_speed, &mut limits.max_speed),
        (args.max_acceleration, &mut limits.max_acceleration),
        (args.max_angular_speed, &mut limits.max_angular_speed),
        (
            args.max_angular_acceleration,
            &mut limits.max_angular_acceleration,
        ),
    ];
    let mut set = false;
    for (value, field) in changes {
        if let Some(v) = value {
            *field = v;
            set = true;
        }
    }
    if set {
        session
            .call(Request::SetLimits(limits))
            .map_err(CliError::from_display)?;
        limits = get(&mut session)?;
    }
    let ([x0, y0, z0], [x1, y1, z1]) = (limits.workspace_min, limits.workspace_max);
    println!(
        "{place}{}: speed {} m/s, acceleration {} m/s^2, angular speed {} rad/s, angular acceleration {} rad/s^2, workspace [{x0}, {y0}, {z0}]..[{x1}, {y1}, {z1}] m, gripper {}..{} m",
        if set { " (set)" } else { "" },
        limits.max_speed,
        limits.max_acceleration,
        limits.max_angular_speed,
        limits.max_angular_acceleration,
        limits.gripper_min,
        limits.gripper_max
    );
    Ok(())
}
