//! `teachonce stop`, `pause`, `resume`: one request to a device's motion. `stop` is
//! taken from any client, keyed or not; `pause` and `resume` on a keyed device only
//! with `--key`.

use teachonce_core::wire::Request;

use crate::client::{connect, LinkArgs};
use crate::error::{CliError, CliResult};

/// Arguments of `teachonce stop`, `pause` and `resume`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The link to the device.
    #[command(flatten)]
    pub link: LinkArgs,
}

/// Sends `request` (`Stop`, `Pause` or `Resume`) and prints the state after it.
pub fn run(args: &Args, request: Request) -> CliResult<()> {
    let mut session = connect(&args.link)?;
    let place = session.transport.describe();
    session.call(request).map_err(CliError::from_display)?;
    let status = session.status().map_err(CliError::from_display)?;
    println!(
        "{place}: {} at t = {:.3} s, tick {}",
        teachonce_core::wire::state_text(status.state),
        status.t,
        status.tick
    );
    Ok(())
}
