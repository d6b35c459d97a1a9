//! `teachonce adapt`: a program adapted to a new scene, written as CSV.

use std::path::{Path, PathBuf};

use super::timing::TimingArgs;
use super::{report_warnings, Model, ObjectsArgs};
use crate::error::{write_error, CliError, CliResult};
use crate::format::adapted_csv::write_trajectory;
use crate::format::program_file::{load_behavior, HostProgram};
use crate::pipeline::{
    adapt_to, duration_line, duration_of, explain_scaling, motion_lines, motion_of, out_rows,
    read_new_scene, scene_warnings, setpoints, ticks_per_row, AdaptOptions, NewScene,
};
use crate::plausibility::{check_adapted_speed, located, Warning};
use teachonce_core::{AdaptReport, MotionStats, Setpoint};

/// Arguments of `teachonce adapt`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Program file written by `teachonce learn`.
    pub program: PathBuf,
    /// New scene JSON (`start` = the robot's current tool pose; optional).
    #[arg(long)]
    pub scene: PathBuf,
    /// Output CSV: `t,x,y,z,qw,qx,qy,qz[,gripper],segment`.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Output rate (Hz): time-scaled, every n-th control tick (the rate must divide
    /// --control-rate), as the device's telemetry; without it, one row per
    /// demonstrated sample at the time the scaled motion passes it.
    #[arg(long, allow_negative_numbers = true)]
    pub rate: Option<f64>,
    /// The transfer model and the blend.
    #[command(flatten)]
    pub model: Model,
    /// How the scene's objects are matched to the program's frames.
    #[command(flatten)]
    pub objects: ObjectsArgs,
    /// How the adapted path is timed.
    #[command(flatten)]
    pub timing: TimingArgs,
    /// Refuse (exit 1, nothing written) when a plausibility check warns (a scene in
    /// millimetres, an adapted peak speed far above the demonstration's).
    #[arg(long)]
    pub strict: bool,
    /// Print one JSON object (rows, moved frames, the durations, the peaks against the
    /// demonstration's, the warnings) instead of the text lines.
    #[arg(long)]
    pub json: bool,
    /// With --robot: skip the joint-space check (else an unreachable scene is
    /// refused and the motion is slowed where joint rates bind).
    #[arg(long, requires = "robot")]
    pub no_check: bool,
    /// With --robot: the arm's current joint angles (rad, comma-separated), the seed
    /// of the joint-space check (default: the profile's rest posture).
    #[arg(
        long,
        requires = "robot",
        value_delimiter = ',',
        allow_negative_numbers = true
    )]
    pub start_joints: Option<Vec<f64>>,
}

/// `teachonce adapt`.
pub fn run(args: &Args) -> CliResult<()> {
    crate::atomic::check_output(&args.output, &[&args.program, &args.scene])
        .map_err(|e| CliError(e.to_string()))?;
    adapt(
        &args.program,
        &args.scene,
        &args.output,
        &AdaptOptions {
            config: args.model.config(),
            rate: args.rate,
            strict_objects: args.objects.strict_objects,
            scaling: args.timing.scaling(),
            joint_check: crate::robot::check::JointCheck {
                skip: args.no_check,
                start_joints: args.start_joints.clone(),
            },
        },
        args.strict,
        args.json,
    )
}

/// What [`reproduce`] made of a program in a new scene.
pub struct Reproduction {
    /// The setpoints, as `adapt` writes them.
    pub rows: Vec<Setpoint>,
    /// What the adaptation did (moved frames, squashed transfers, limited windows).
    pub report: AdaptReport,
    /// Peaks of the demonstration.
    pub demo_motion: MotionStats,
    /// Peaks of the rows.
    pub result_motion: MotionStats,
    /// What looks wrong (printed as warnings; errors under `--strict`).
    pub warnings: Vec<Warning>,
    /// The joint-space check (`--robot`), and the arm.
    pub joints: Option<(crate::robot::check::Fitted, crate::robot::Arm)>,
}

/// Refuses an output rate that is not a positive number of Hz, or, time-scaled,
/// does not divide the control rate.
fn check_rate(options: &AdaptOptions) -> CliResult<()> {
    if let Some(rate) = options.rate {
        if !(rate.is_finite() && rate > 0.0) {
            return Err(CliError(format!(
                "--rate {rate}: must be a positive number of Hz; fix: e.g. --rate 1000"
            )));
        }
    }
    if let (Some(rate), Some(scaling)) = (options.rate, &options.scaling) {
        ticks_per_row(scaling.control_rate_hz, rate)?;
    }
    Ok(())
}

/// Adapts `program` to `scene` with `options` (the rate checked first) and
/// measures the result: what `adapt` writes and reports.
pub fn reproduce(
    program: &HostProgram,
    scene: &NewScene,
    options: &AdaptOptions,
) -> CliResult<Reproduction> {
    check_rate(options)?;
    let adapted = adapt_to(program, scene, &options.config)?;
    let explain = |e| explain_scaling(e, program, scene, options.scaling.as_ref());
    let robot = options
        .scaling
        .as_ref()
        .and_then(|s| s.robot.map(|r| (s, r)))
        .filter(|_| !options.joint_check.skip);
    let (rows, joints) = match robot {
        Some((scaling, profile)) => {
            let arm = profile.arm();
            let start = options.joint_check.start_joints.as_deref();
            crate::robot::check::check_start_joints(start, &arm)?;
            let (fitted, stream) =
                crate::robot::check::fit(&adapted, scaling, &arm, start, || ()).map_err(explain)?;
            if let Some(line) = crate::robot::check::describe(&fitted.report, &arm) {
                return Err(CliError(format!("{}: {line}", scene.path.display())));
            }
            let rows = if options.rate == Some(f64::from(scaling.control_rate_hz)) {
                stream
            } else {
                setpoints(&adapted, options.rate, Some(&fitted.scaling)).map_err(explain)?
            };
            (rows, Some((fitted, arm)))
        }
        None => (
            setpoints(&adapted, options.rate, options.scaling.as_ref()).map_err(explain)?,
            None,
        ),
    };
    let (demo_motion, result_motion) = motion_of(program, &rows);
    let mut warnings = scene_warnings(&scene.path, &scene.file);
    warnings.extend(located(
        &scene.path,
        check_adapted_speed(&demo_motion, &result_motion),
    ));
    Ok(Reproduction {
        rows,
        report: adapted.report(),
        demo_motion,
        result_motion,
        warnings,
        joints,
    })
}

/// Adapts the program in `program_path` to the scene in `scene_path`, writes the
/// trajectory to `out` and prints its peaks against the demonstration's (as one
/// JSON object with `json`).
pub fn adapt(
    program_path: &Path,
    scene_path: &Path,
    out: &Path,
    options: &AdaptOptions,
    strict: bool,
    json: bool,
) -> CliResult<()> {
    check_rate(options)?;
    let (program, resources) = load_behavior(program_path)?;
    let scene = read_new_scene(scene_path, &program, &resources, options.strict_objects)?;
    let Reproduction {
        rows,
        report,
        demo_motion,
        result_motion,
        warnings,
        joints,
    } = reproduce(&program, &scene, options)?;
    report_warnings(&warnings, strict)?;
    write_trajectory(out, &out_rows(&program, &rows)).map_err(|e| write_error(out, &e))?;
    if json {
        let duration = duration_of(&rows);
        let value = serde_json::json!({
            "output": out.display().to_string(),
            "rows": rows.len(),
            "rate_hz": options.rate,
            "time_scaled": options.scaling.is_some(),
            "frames": program.frames().len(),
            "moved_frames": report.moved_frames,
            "squashed_transfers": report.squashed_transfers,
            "limited_windows": report.limited_windows,
            "demonstration_duration_s": program.duration(),
            "duration_s": duration,
            "duration_ratio": duration / program.duration(),
            "peaks": result_motion,
            "demonstration_peaks": demo_motion,
            "peak_ratios": result_motion.ratio_to(&demo_motion),
            "joint_check": joints.as_ref().map(|(f, arm)| crate::robot::check::json(&f.report, arm, f.dilation)),
            "warnings": warnings.iter().map(ToString::to_string).collect::<Vec<_>>(),
        });
        return super::print_json(&value);
    }
    println!(
        "wrote {}: {} rows{}; {} of {} frames moved{}",
        out.display(),
        rows.len(),
        options
            .rate
            .map_or(String::new(), |r| format!(" at {r} Hz")),
        report.moved_frames,
        program.frames().len(),
        if report.squashed_transfers > 0 {
            format!(
                "; warning: {} transfer(s) squashed (objects closer than their hulls)",
                report.squashed_transfers
            )
        } else {
            String::new()
        }
    );
    if report.limited_windows > 0 {
        println!(
            "  warning: {} transfer(s) lack the room to spread their correction within the speed bound (the objects turned too far for the demonstrated motion); check the peaks below",
            report.limited_windows
        );
    }
    println!(
        "  {}",
        duration_line(&program, &rows, options.scaling.as_ref())
    );
    for line in motion_lines(&demo_motion, &result_motion) {
        println!("  {line}");
    }
    if let Some((fitted, arm)) = &joints {
        println!("  {}", crate::robot::check::fitted_line(fitted, arm));
        for line in crate::robot::check::summary(&fitted.report, arm) {
            println!("    {line}");
        }
    }
    Ok(())
}
