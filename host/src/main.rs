//! `teachonce`: teach a robot a task from one demonstration and adapt it to new
//! object poses. See `teachonce --help` and the README.
#![deny(unsafe_code)]

use std::process::ExitCode;

use clap::Parser;
use teachonce::cmd::Cli;

fn main() -> ExitCode {
    match Cli::parse().run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("teachonce: error: {e}");
            ExitCode::FAILURE
        }
    }
}
