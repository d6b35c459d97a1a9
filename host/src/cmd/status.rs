//! `teachonce status`: a device's state, why it stopped, the run time, and what each
//! slot holds (sequence, version, length, CRC, signed).

use serde::Serialize;
use teachonce_core::wire::{state_text, ProgramInfo, StopReason};

use crate::client::{connect, LinkArgs};
use crate::error::{CliError, CliResult};

/// Arguments of `teachonce status`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The link to the device.
    #[command(flatten)]
    pub link: LinkArgs,
    /// Print JSON: `state` (idle|running|paused|stopped|done), `reason`, ...
    #[arg(long)]
    pub json: bool,
}

/// What the host watchdog did, in the status.
#[derive(Serialize, Debug)]
struct WatchdogStop {
    silent_ms: u32,
    braking_ms: u32,
    braking_mm: u32,
}

/// How the device braked to rest after a stop (the host's or the watchdog's).
#[derive(Serialize, Debug)]
struct Braking {
    braking_ms: u32,
    braking_mm: u32,
}

/// A slot's program in the status.
#[derive(Serialize, Debug)]
struct SlotStatus {
    slot: u8,
    sequence: u32,
    version: u32,
    length: u32,
    crc: String,
    signed: bool,
    duration_s: f32,
    behavior: Option<String>,
}

/// The status as printed with `--json`.
#[derive(Serialize, Debug)]
struct StatusReport {
    state: &'static str,
    /// The device's limits (m, s, rad; `max_jerk` m/s^3, `max_angular_jerk` rad/s^3).
    limits: teachonce_core::wire::Limits,
    /// host|limit|adapt|fault|watchdog (null unless stopped or refused).
    reason: Option<&'static str>,
    reason_text: Option<String>,
    watchdog: Option<WatchdogStop>,
    braking: Option<Braking>,
    slot_running: Option<u8>,
    tick: u32,
    run_time_s: f64,
    t: f32,
    uploading: bool,
    keyed: bool,
    slots: Vec<Option<SlotStatus>>,
}

fn reason_word(r: &StopReason) -> &'static str {
    match r {
        StopReason::Host { .. } => "host",
        StopReason::Limit(_) => "limit",
        StopReason::Adapt(_) => "adapt",
        StopReason::Watchdog { .. } => "watchdog",
        _ => "fault",
    }
}

fn slot_status(slot: u8, info: ProgramInfo) -> SlotStatus {
    SlotStatus {
        slot,
        sequence: info.sequence,
        version: info.version,
        length: info.len,
        crc: format!("{:#010x}", info.crc),
        signed: info.signed,
        duration_s: info.duration,
        behavior: info.behavior.map(|b| b.name.to_string()),
    }
}

/// `teachonce status`.
pub fn run(args: &Args) -> CliResult<()> {
    let mut session = connect(&args.link)?;
    let place = session.transport.describe();
    let s = session.status().map_err(CliError::from_display)?;
    let mut slots = Vec::new();
    for slot in 0..session.info.slots {
        let info = session.slot_info(slot).map_err(CliError::from_display)?;
        slots.push(info.map(|i| slot_status(slot, i)));
    }
    let limits = super::limits::get_limits(&mut session)?;
    let rate = f64::from(session.info.control_rate_hz.max(1));
    let report = StatusReport {
        state: state_text(s.state),
        limits,
        reason: s.reason.as_ref().map(reason_word),
        reason_text: s.reason.map(|r| r.to_string()),
        watchdog: match s.reason {
            Some(StopReason::Watchdog {
                silent_ms,
                braking_ms,
                braking_mm,
            }) => Some(WatchdogStop {
                silent_ms,
                braking_ms,
                braking_mm,
            }),
            _ => None,
        },
        braking: match s.reason {
            Some(
                StopReason::Host {
                    braking_ms,
                    braking_mm,
                }
                | StopReason::Watchdog {
                    braking_ms,
                    braking_mm,
                    ..
                },
            ) => Some(Braking {
                braking_ms,
                braking_mm,
            }),
            _ => None,
        },
        slot_running: s.slot,
        tick: s.tick,
        run_time_s: f64::from(s.tick) / rate,
        t: s.t,
        uploading: s.uploading,
        keyed: session.info.keyed,
        slots,
    };
    if args.json {
        return super::print_json(&report);
    }
    println!(
        "{place}: {}{}; slot {}, tick {} ({:.3} s of run time), program time {:.3} s{}",
        report.state,
        report
            .reason_text
            .as_ref()
            .map_or(String::new(), |r| format!(" ({r})")),
        report
            .slot_running
            .map_or("-".to_string(), |s| s.to_string()),
        report.tick,
        report.run_time_s,
        report.t,
        if report.uploading { ", uploading" } else { "" }
    );
    println!("limits: {}", super::limits::describe(&report.limits));
    for (slot, info) in report.slots.iter().enumerate() {
        match info {
            Some(i) => println!(
                "slot {slot}: sequence {}, version {}, {} bytes, CRC {}, {}{}",
                i.sequence,
                i.version,
                i.length,
                i.crc,
                if i.signed { "signed" } else { "unsigned" },
                i.behavior
                    .as_ref()
                    .map_or(String::new(), |b| format!(", behavior `{b}`"))
            ),
            None => println!("slot {slot}: empty"),
        }
    }
    Ok(())
}
