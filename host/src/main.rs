//! `teachonce`: teach a robot a task from one demonstration and adapt it to new
//! object poses. See `teachonce --help` and the README.
#![deny(unsafe_code)]

use std::process::ExitCode;

use clap::Parser;
use teachonce::cmd::Cli;

fn main() -> ExitCode {
    quiet_when_stdout_closes();
    match Cli::parse().run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("teachonce: error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `teachonce inspect p.teach | head`: when the reader closes the pipe, `println!`
/// panics; a Unix tool ends quietly instead, with the shell's status for SIGPIPE.
fn quiet_when_stdout_closes() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or_default();
        if message.starts_with("failed printing to stdout") {
            std::process::exit(141);
        }
        default(info);
    }));
}
