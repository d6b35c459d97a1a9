//! `teachonce stop`, `pause`, `resume`: one request to a device's motion. `stop` is
//! taken from any client, keyed or not, and sent first, before the hello;
//! `pause` and `resume` on a keyed device only with `--key`.

use teachonce_core::wire::Request;

use crate::client::{connect, unintroduced, LinkArgs};
use crate::error::{CliError, CliResult};

/// Arguments of `teachonce stop`, `pause` and `resume`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The link to the device.
    #[command(flatten)]
    pub link: LinkArgs,
}

/// Sends `request` (`Stop`, `Pause` or `Resume`) and prints the state after it (after
/// a stop or a pause, once the arm is at rest: the tick count no longer moves, at
/// most 2 s).
pub fn run(args: &Args, request: Request) -> CliResult<()> {
    let to_rest = matches!(request, Request::Stop | Request::Pause);
    // Stop goes first, before the hello: every device takes it from anyone, and a
    // hello that fails (or takes a stale reply for its own) must not leave the arm
    // moving. The hello and the status after it confirm.
    let stop_first = request == Request::Stop;
    let mut session = if stop_first {
        unintroduced(&args.link)?
    } else {
        connect(&args.link)?
    };
    session.call(request).map_err(CliError::from_display)?;
    if stop_first {
        session.hello().map_err(CliError::from_display)?;
    }
    let place = session.transport.describe();
    let mut status = session.status().map_err(CliError::from_display)?;
    let give_up = std::time::Instant::now() + std::time::Duration::from_secs(2);
    while to_rest && std::time::Instant::now() < give_up {
        std::thread::sleep(std::time::Duration::from_millis(20));
        let next = session.status().map_err(CliError::from_display)?;
        let at_rest = next.tick == status.tick;
        status = next;
        if at_rest {
            break;
        }
    }
    println!(
        "{place}: {} at t = {:.3} s, tick {}{}",
        teachonce_core::wire::state_text(status.state),
        status.t,
        status.tick,
        status.reason.map_or(String::new(), |r| format!(" ({r})"))
    );
    Ok(())
}
