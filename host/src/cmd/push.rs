//! `teachonce push`: a program (or a trajectory) into a slot of a device.

use std::path::PathBuf;

use teachonce_core::method::program::Name;
use teachonce_core::wire::{BehaviorTag, ProgramKind, Reply, Request};

use crate::client::{connect, read_key, trajectory_program, upload, LinkArgs, UploadPlan};
use crate::convert::MAX_NAME_BYTES;
use crate::error::{CliError, CliResult};
use crate::format::program_file::{compact_bytes, load_program};

/// Arguments of `teachonce push`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Program file written by `teachonce learn` (with --trajectory: an adapted CSV).
    pub program: PathBuf,
    /// The link to the device.
    #[command(flatten)]
    pub link: LinkArgs,
    /// Program slot on the device.
    #[arg(long, default_value_t = 0)]
    pub slot: u8,
    /// The program's version (default: one above the slot's); a keyed device
    /// refuses one not above the slot's, unless --allow-rollback.
    #[arg(long)]
    pub version: Option<u32>,
    /// Install a version not above the slot's on purpose (signed as such).
    #[arg(long)]
    pub allow_rollback: bool,
    /// PROGRAM is an adapted trajectory CSV for plain playback.
    #[arg(long)]
    pub trajectory: bool,
    /// Keep the program as a behavior of this name (1 to 15 bytes, unique on the
    /// device), for `teachonce run --behaviors`. The device builds its Mealy machine
    /// and resources and warns of behaviors no scene tells apart from it.
    #[arg(long, conflicts_with = "trajectory")]
    pub name: Option<String>,
    /// The behavior's priority in the device's executive (higher first; a higher one
    /// takes the arm at the next safe point).
    #[arg(long, requires = "name", default_value_t = 0)]
    pub priority: u8,
    /// After the upload, set the device's Cartesian limits to this arm's published
    /// ones times --limit-scale (as `teachonce limits --robot`).
    #[arg(long, value_parser = super::timing::robot_profile)]
    pub robot: Option<crate::robot::RobotProfile>,
    /// Share of the robot profile's limits to set.
    #[arg(long, default_value_t = crate::robot::DEFAULT_LIMIT_SCALE, requires = "robot")]
    pub limit_scale: f32,
}

fn behavior_tag(args: &Args) -> CliResult<Option<BehaviorTag>> {
    let Some(text) = &args.name else {
        return Ok(None);
    };
    let name = Name::try_from(text.as_str())
        .ok()
        .filter(|n| !n.is_empty())
        .ok_or_else(|| {
            CliError(format!(
                "--name `{text}`: a behavior's name has 1 to {MAX_NAME_BYTES} bytes; fix: use a shorter name"
            ))
        })?;
    Ok(Some(BehaviorTag {
        name,
        priority: args.priority,
    }))
}

/// `teachonce push`.
pub fn run(args: &Args) -> CliResult<()> {
    let (program_path, link, slot, trajectory) =
        (&args.program, &args.link, args.slot, args.trajectory);
    let key = args.link.key.as_deref().map(read_key).transpose()?;
    let behavior = behavior_tag(args)?;
    let (program, payload, kind) = if trajectory {
        let (p, bytes) = trajectory_program(program_path)?;
        (p, bytes, ProgramKind::Trajectory)
    } else {
        // Encoded from the program read, so that an older file (postcard, quantised
        // on reading) uploads in the compact encoding too.
        let program = load_program(program_path)?;
        let payload = compact_bytes(&*program)?;
        (program, payload, ProgramKind::Program)
    };
    let mut plan = UploadPlan::new(&program, payload, kind, key.as_deref())
        .ok_or_else(|| CliError("the key must be 16 to 64 bytes".into()))?;
    plan.behavior = behavior.clone();
    plan.version = args.version;
    plan.rollback = args.allow_rollback;
    let mut session = connect(link)?;
    let place = session.transport.describe();
    if usize::from(slot) >= usize::from(session.info.slots) {
        return Err(CliError(format!(
            "{place}: --slot {slot}: the device has slots 0..{}; fix: choose one of them",
            session.info.slots.saturating_sub(1)
        )));
    }
    let bar = indicatif::ProgressBar::new(plan.payload.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {bytes}/{total_bytes} {bytes_per_sec} eta {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let report = upload(&mut session, slot, &plan, |done, _| {
        bar.set_position(done as u64);
    });
    bar.finish_and_clear();
    let report = report.map_err(CliError::from_display)?;
    println!(
        "pushed {} to slot {slot} on {place}: {} bytes in {:.2} s ({:.1} kB/s), {} retries; slot sequence {}, version {}, CRC {:#010x}{}",
        program_path.display(),
        report.bytes,
        report.seconds,
        report.bytes as f64 / report.seconds.max(1e-9) / 1000.0,
        report.retries,
        report.sequence,
        report.version,
        report.crc,
        if plan.key.is_some() { ", signed" } else { "" }
    );
    if let Some(tag) = &behavior {
        println!(
            "slot {slot} holds behavior `{}`, priority {}",
            tag.name, tag.priority
        );
    }
    if let Some(profile) = &args.robot {
        let current = super::limits::get_limits(&mut session)?;
        let limits = super::limits::set_limits(
            &mut session,
            super::limits::with_robot(current, profile, args.limit_scale),
        )?;
        println!(
            "{place}: limits of {} (x{}): {}",
            profile.name,
            args.limit_scale,
            super::limits::describe(&limits)
        );
    }
    for other in &report.contradicts {
        let name = match session.call(Request::SlotInfo { slot: *other }) {
            Ok(Reply::SlotInfo(Some(info))) => info.behavior.map(|b| b.name),
            _ => None,
        };
        eprintln!(
            "warning: {place}: the behavior in slot {slot} and `{}` in slot {other} are contradictory demonstrations: the same conditions and resources, so no scene tells them apart; fix: demonstrate one of them with another object, or remove one (push another program into its slot)",
            name.as_deref().unwrap_or("?")
        );
    }
    Ok(())
}
