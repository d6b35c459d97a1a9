//! `teachonce check`: the adapted, time-scaled stream in an arm's joint space before
//! anything moves.

use std::fmt::Write as _;
use std::path::PathBuf;

use super::timing::TimingArgs;
use super::{Model, ObjectsArgs};
use crate::error::{write_error, CliError, CliResult};
use crate::format::program_file::load_behavior;
use crate::pipeline::{adapt_to, explain_scaling, read_new_scene};
use crate::robot::check::{check_start_joints, describe, fit, fitted_line, json, summary};
use crate::robot::{urdf, Arm};

/// Arguments of `teachonce check`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Program file written by `teachonce learn`.
    pub program: PathBuf,
    /// The scene to adapt to (as `adapt --scene`).
    #[arg(long)]
    pub scene: PathBuf,
    /// Any arm: its URDF (with --base-link and --tool-link; instead of --robot's
    /// kinematics). The Cartesian limits then come from the --max-* options.
    #[arg(long, requires_all = ["base_link", "tool_link"], conflicts_with = "robot")]
    pub urdf: Option<PathBuf>,
    /// The URDF link of the robot base (the scenes' world frame).
    #[arg(long, requires = "urdf")]
    pub base_link: Option<String>,
    /// The URDF link of the tool centre point (the demonstration's tool frame).
    #[arg(long, requires = "urdf")]
    pub tool_link: Option<String>,
    /// The arm's current joint angles (rad, comma-separated, base first); default:
    /// its rest posture, relaxed onto the scene's start.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub start_joints: Option<Vec<f64>>,
    /// Write the joint angles at the control rate: `t,q1..qN` (s, rad).
    #[arg(long)]
    pub joints_out: Option<PathBuf>,
    /// The transfer model and the blend.
    #[command(flatten)]
    pub model: Model,
    /// How the scene's objects are matched to the program's frames.
    #[command(flatten)]
    pub objects: ObjectsArgs,
    /// How the adapted path is timed (--robot names the arm).
    #[command(flatten)]
    pub timing: TimingArgs,
    /// Print one JSON object instead of the text lines.
    #[arg(long)]
    pub json: bool,
}

/// `teachonce check`.
pub fn run(args: &Args) -> CliResult<()> {
    if let Some(out) = &args.joints_out {
        crate::atomic::check_output(out, &[&args.program, &args.scene])
            .map_err(|e| CliError(e.to_string()))?;
    }
    let arm: Arm = match (&args.timing.robot, &args.urdf) {
        (Some(profile), _) => profile.arm(),
        (None, Some(path)) => urdf::read(
            path,
            args.base_link.as_deref().unwrap_or_default(),
            args.tool_link.as_deref().unwrap_or_default(),
        )?,
        (None, None) => {
            return Err(CliError(
                "check: no arm; fix: give --robot NAME (`teachonce robots`) or --urdf FILE --base-link L --tool-link L"
                    .into(),
            ))
        }
    };
    let start = args.start_joints.as_deref();
    check_start_joints(start, &arm)?;
    let Some(scaling) = args.timing.scaling() else {
        return Err(CliError(
            "check: --no-time-scaling: the check runs on the time-scaled stream the device sends; fix: leave it out".into(),
        ));
    };
    let (program, resources) = load_behavior(&args.program)?;
    let scene = read_new_scene(
        &args.scene,
        &program,
        &resources,
        args.objects.strict_objects,
    )?;
    let adapted = adapt_to(&program, &scene, &args.model.config())?;
    // The stream `adapt --robot` writes: slowed where the joint rates bind.
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "check {spinner} {pos} setpoints solved ({elapsed})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
    );
    let (fitted, _) = fit(&adapted, &scaling, &arm, start, || bar.inc(1))
        .map_err(|e| explain_scaling(e, &program, &scene, Some(&scaling)))?;
    bar.finish_and_clear();
    let report = &fitted.report;
    // Only a passed check writes the joints (no partial outputs).
    if let (Some(out), true) = (&args.joints_out, report.passed()) {
        let mut text = String::from("t");
        for j in 1..=arm.chain.dof() {
            let _ = write!(text, ",q{j}");
        }
        text.push('\n');
        for (t, q) in report.t.iter().zip(&report.q) {
            let _ = write!(text, "{}", *t as f32);
            for v in q.iter() {
                let _ = write!(text, ",{v}");
            }
            text.push('\n');
        }
        crate::atomic::write_atomic(out, text.as_bytes()).map_err(|e| write_error(out, &e))?;
    }
    if args.json {
        super::print_json(&json(report, &arm, fitted.dilation))?;
    } else {
        println!("{}", fitted_line(&fitted, &arm));
        for line in summary(report, &arm) {
            println!("{line}");
        }
    }
    match describe(report, &arm) {
        None => Ok(()),
        Some(line) => Err(CliError(format!("{}: {line}", args.scene.display()))),
    }
}
