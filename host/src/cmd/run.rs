//! `teachonce run`: start a slot's program on a device with a new scene (or a
//! timeline of scenes) and record the setpoints it streams.

use std::path::{Path, PathBuf};

use teachonce_core::wire::{state_text, RunState, SceneUpdate, Status, MAX_TIMED_SCENES};
use teachonce_core::Pose;

use super::Model;
use crate::atomic::write_atomic;
use crate::client::{connect, execute_timeline, scene_update, wire_scene, LinkArgs};
use crate::error::{write_error, CliError, CliResult};
use crate::format::adapted_csv::{format_trajectory, OutRow};
use crate::format::timeline::read_timeline;

/// Arguments of `teachonce run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The link to the device.
    #[command(flatten)]
    pub link: LinkArgs,
    /// Program slot on the device.
    #[arg(long, default_value_t = 0)]
    pub slot: u8,
    /// Run behaviors instead of one slot: the names they were pushed with
    /// (`teachonce push --name`), each `NAME` (requested at the start) or
    /// `NAME@SECONDS` (requested at that time of the run), comma separated. The
    /// device's executive runs them segment by segment on one arm and gripper:
    /// a segment starts only when its objects are in the scene, a behavior waits
    /// at a segment boundary for what is missing (holding what it holds), the arm
    /// goes to the highest priority that can go on (preemption only at a boundary
    /// with the gripper empty). Each decision is printed with its time. Output
    /// columns: those of `adapt`, then `behavior`. Exit status 0 when every
    /// requested behavior finished, 1 when one cannot go on (says which waits for
    /// what).
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub behaviors: Vec<String>,
    /// With --behaviors: compute the run on the host with the device's executive
    /// (the same core code) instead of on a device; needs --program for each.
    #[arg(long, requires = "behaviors")]
    pub dry_run: bool,
    /// With --dry-run: a behavior's program, `NAME[:PRIORITY]=PROGRAM.json` (as
    /// pushed with `--name NAME --priority PRIORITY`). Repeatable.
    #[arg(long = "program", requires = "dry_run")]
    pub programs: Vec<String>,
    /// With --dry-run: the device's control rate, Hz (its limits are the
    /// simulator's defaults).
    #[arg(long, default_value_t = 1000, requires = "dry_run")]
    pub control_rate: u32,
    /// New scene JSON (`start` = the robot's current tool pose; optional): the
    /// one-entry shorthand of --timeline.
    #[arg(
        long,
        required_unless_present = "timeline",
        conflicts_with = "timeline"
    )]
    pub scene: Option<PathBuf>,
    /// Timeline JSON: `[{"t": seconds, "scene": <scene JSON>}, ...]`, each entry the
    /// complete scene from that time of the run on (the first at t = 0, times
    /// increasing, at most 4 after it). The device applies each at the control tick
    /// that reaches its time (re-adapting from the segment it is in), so the run is
    /// the same every time.
    #[arg(long)]
    pub timeline: Option<PathBuf>,
    /// Output CSV: `t,x,y,z,qw,qx,qy,qz[,gripper],segment`.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Telemetry rate (Hz); must divide the device's control rate.
    #[arg(long, default_value_t = 100.0)]
    pub telemetry_rate: f64,
    /// The transfer model and the blend.
    #[command(flatten)]
    pub model: Model,
}

/// `teachonce run`.
pub fn run(args: &Args) -> CliResult<()> {
    if !args.behaviors.is_empty() {
        return super::run_behaviors::run(args);
    }
    let inputs: Vec<&Path> = args
        .scene
        .iter()
        .chain(&args.timeline)
        .map(PathBuf::as_path)
        .collect();
    crate::atomic::check_output(&args.output, &inputs).map_err(|e| CliError(e.to_string()))?;
    let (link, slot, out, telemetry_rate) =
        (&args.link, args.slot, &args.output, args.telemetry_rate);
    let config = args.model.config();
    let mut session = connect(link)?;
    // Ctrl-C, SIGTERM, SIGHUP: stop the arm, then exit with an error. (A `kill -9`
    // cannot be caught: the device's watchdog stops the arm when heartbeats stop.)
    let interrupt = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = interrupt.clone();
    ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::SeqCst))
        .map_err(|e| CliError(format!("cannot handle Ctrl-C: {e}")))?;
    session.interrupt = Some(interrupt);
    let place = session.transport.describe();
    let info = session
        .slot_info(slot)
        .map_err(CliError::from_display)?
        .ok_or_else(|| CliError(format!("{place}: slot {slot} holds no program; fix: teachonce push PROGRAM --slot {slot} first")))?;
    let (scene, later) = read_scenes(args, info.start)?;
    let every = telemetry_every(session.info.control_rate_hz, telemetry_rate)?;
    let max_seconds = f64::from(info.duration) * 2.0 + 30.0;
    let report = execute_timeline(
        &mut session,
        slot,
        scene,
        &later,
        every,
        config,
        max_seconds,
    )
    .map_err(CliError::from_display)?;
    let s = &report.status;
    if report.missing > 0 {
        return Err(missing_rows(
            &place,
            report.missing,
            report.rows.len(),
            s,
            out,
        ));
    }
    let rows: Vec<OutRow> = report
        .rows
        .iter()
        .map(|t| OutRow {
            t: t.t,
            position: t.pose.position,
            orientation_wxyz: t.pose.orientation,
            gripper: info.has_gripper.then_some(t.gripper),
            segment: u32::from(t.segment),
        })
        .collect();
    write_atomic(out, format_trajectory(&rows).as_bytes()).map_err(|e| write_error(out, &e))?;
    match s.state {
        RunState::Done => {
            println!(
                "ran slot {slot} on {place}: {} ticks ({:.3} s of motion), wrote {}: {} rows at {telemetry_rate} Hz{}",
                s.tick,
                s.t,
                out.display(),
                rows.len(),
                refetched_note(report.refetched)
            );
            Ok(())
        }
        state => Err(CliError(format!(
            "{place}: the motion {} at t = {:.3} s: {}; wrote the {} rows executed to {}",
            state_text(state),
            s.t,
            s.reason
                .map_or("no reason given".to_string(), |r| r.to_string()),
            rows.len(),
            out.display()
        ))),
    }
}

/// The scene at t = 0 and the later ones of --scene or --timeline, as wire scenes
/// (`program_start` where a scene has no `start`).
pub(super) fn read_scenes(
    args: &Args,
    program_start: Pose,
) -> CliResult<(SceneUpdate, Vec<(f32, SceneUpdate)>)> {
    let timeline = args.timeline.as_deref().map(read_timeline).transpose()?;
    match (&timeline, &args.timeline, &args.scene) {
        (Some(entries), Some(path), _) => {
            if entries.len() > MAX_TIMED_SCENES + 1 {
                return Err(CliError(format!(
                    "{}: {} entries; the device schedules at most {MAX_TIMED_SCENES} after the one at t = 0; fix: merge entries",
                    path.display(),
                    entries.len()
                )));
            }
            let mut wire = Vec::with_capacity(entries.len());
            for e in entries {
                wire.push((e.t as f32, wire_scene(path, &e.scene, program_start)?));
            }
            let first = wire.remove(0).1;
            Ok((first, wire))
        }
        (_, _, Some(path)) => Ok((scene_update(path, program_start)?, Vec::new())),
        _ => Err(CliError("give --scene or --timeline".into())),
    }
}

/// The error of a run with telemetry rows missing: lost on the link and gone from
/// the device's ring before they could be fetched again. Nothing is written: a
/// recording with holes is never taken for the run.
pub(super) fn missing_rows(
    place: &str,
    missing: usize,
    received: usize,
    status: &Status,
    out: &Path,
) -> CliError {
    CliError(format!(
        "{place}: {missing} of {} telemetry rows are missing: lost on the link and gone from the device's ring of the latest rows before they could be fetched again (the motion {} at t = {:.3} s{}); nothing written to {}; fix: run again on a cleaner link, or lower --telemetry-rate",
        missing + received,
        state_text(status.state),
        status.t,
        status.reason.map_or(String::new(), |r| format!(": {r}")),
        out.display()
    ))
}

/// `, N fetched again` when rows lost on the link were fetched again.
pub(super) fn refetched_note(refetched: usize) -> String {
    if refetched == 0 {
        String::new()
    } else {
        format!(" ({refetched} lost on the link and fetched again)")
    }
}

/// Control ticks per telemetry row at `telemetry_rate` Hz on a device at `rate` Hz.
pub(super) fn telemetry_every(rate: u32, telemetry_rate: f64) -> CliResult<u16> {
    let every = f64::from(rate) / telemetry_rate;
    if !(telemetry_rate.is_finite() && telemetry_rate > 0.0)
        || every.fract() != 0.0
        || every < 1.0
        || every > f64::from(u16::MAX)
    {
        return Err(CliError(format!(
            "--telemetry-rate {telemetry_rate}: must divide the device's control rate of {rate} Hz; fix: e.g. --telemetry-rate 100"
        )));
    }
    Ok(every as u16)
}
