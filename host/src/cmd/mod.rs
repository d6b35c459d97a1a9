//! The `teachonce` subcommands, one module each: its clap `Args` and its `run`.
//! Every command reads and checks all its inputs first and writes its outputs
//! last, atomically, so an error never leaves a partial file.

pub mod adapt;
pub mod check;
pub mod control;
pub mod demo;
pub mod eval;
pub mod import;
pub mod inspect;
pub mod learn;
pub mod limits;
pub mod plot;
pub mod push;
pub mod robots;
pub mod run;
mod run_behaviors;
pub mod select;
pub mod status;
pub mod synth;
pub mod timing;

use clap::{Parser, Subcommand, ValueEnum};
use teachonce_core::{AdaptConfig, BlendShape, StartMapping, TransferModel, TransferWindow};

use crate::error::CliResult;
use crate::pipeline::LearnOptions;

/// One-shot robot programming by demonstration: learn a task from one guided
/// demonstration, adapt it to new positions and orientations of the objects.
///
/// Units: metres, seconds. Quaternions: unit, scalar first (w, x, y, z) in every
/// file teachonce writes; demonstrations may use `qx,qy,qz,qw` columns too.
/// Poses are in the robot base (world) frame, z up.
#[derive(Parser, Debug)]
#[command(name = "teachonce", version, about, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Learn a program from one demonstration and the objects of its scene.
    ///
    /// The scene's objects are the demonstration's frames; f_0 is the first sample.
    Learn(learn::Args),
    /// Adapt a program to a new scene and write the trajectory as CSV.
    ///
    /// Each frame takes an object of its kind (by name when there is one, else the
    /// one keeping the demonstrated distances between the frames; the choice is
    /// noted); objects of other kinds are ignored with a note (--strict-objects
    /// refuses them). Prints the peak linear and angular speed and acceleration of the
    /// result against the demonstration's.
    Adapt(adapt::Args),
    /// Show a program's frames, segments, thresholds and sizes, and its behavior.
    ///
    /// The behavior: its resources (arm, gripper, one object per frame, what is held
    /// when) and its Mealy machine (one state per segment: the condition to enter it,
    /// the objects that must be present, and its action, the segment's samples).
    Inspect(inspect::Args),
    /// Plot the demonstration and its reproductions (top and side view) as SVG.
    Plot(plot::Args),
    /// Quickstart: generate a pick-and-place demonstration, learn it, adapt it to
    /// new scenes, write CSVs and an SVG plot.
    Demo(demo::Args),
    /// Upload a program into a slot of a device (or of teachonce-firmware-sim).
    ///
    /// The upload goes to the slot's inactive copy and becomes active only when the
    /// device has verified it (length, CRC-32, signature, content).
    Push(push::Args),
    /// Start a slot's program (or, with --behaviors, the device's executive on named
    /// behaviors) on a device with a scene or a timeline of scenes and record the
    /// setpoints.
    ///
    /// Writes the setpoint telemetry as CSV with the columns of `adapt` (and
    /// `behavior` with --behaviors). A timeline is `[{"t": seconds, "scene": <scene
    /// JSON>}, ...]`, each entry the complete scene from that time of the run on.
    /// Behaviors (pushed with `push --name`) run segment by segment: a segment starts
    /// only when its objects are in the scene, a behavior waits at a boundary for what
    /// is missing, holding what it holds (its gripper stays its own), and the arm goes
    /// to the highest priority at safe points; see --behaviors.
    Run(run::Args),
    /// Stop a device's motion (taken from any client, keyed or not).
    Stop(control::Args),
    /// Pause a device's motion: it slows to rest along its path within the limits
    /// (returns once at rest).
    Pause(control::Args),
    /// Resume a paused motion from where it came to rest.
    Resume(control::Args),
    /// A device's state, stop reason, run time and what each slot holds.
    Status(status::Args),
    /// Show a device's limits, or set those given.
    Limits(limits::Args),
    /// Rank programs (behaviors) for a scene: which can run, which cannot and why.
    ///
    /// Each program is ready (every state's condition holds), partial (it can start,
    /// then waits for an object) or blocked, with the state it cannot enter and the
    /// object it waits for, and the object each frame takes (by which rule).
    /// Warns about contradictory demonstrations (the same conditions and resources).
    Select(select::Args),
    /// Pairwise cross validation over task directories (NAME.csv + NAME.scene.json).
    Eval(eval::Args),
    /// Generate the paper's experiment series (synthetic, not human data) for `eval`.
    #[command(long_about = crate::generate::series::HELP)]
    Synth(synth::Args),
    /// Check the adapted, time-scaled motion in an arm's joint space before anything
    /// moves.
    ///
    /// Solves inverse kinematics at every control tick (seeded with the previous
    /// solution; a 7-joint arm's redundancy pulled toward its rest posture) and
    /// reports reach, joint-limit margins, joint velocity, acceleration and jerk
    /// against the arm's limits, and the closest approach to a singularity. Exit 0
    /// when all hold, else 1 with one line naming time, joint, value, limit and a fix.
    Check(check::Args),
    /// List the built-in robot profiles (--robot): published limits and sources.
    Robots(robots::Args),
    /// Import a demonstration CSV and its scene JSON from a ROS 2 bag (MCAP).
    ///
    /// The tool pose from the tf tree (--base-frame, --tool-frame; /tf and
    /// /tf_static chained, interpolated as tf2 does) or a PoseStamped topic, the
    /// gripper from a JointState joint, the objects from tf frames at the start.
    Import(import::Args),
}

impl Cli {
    /// Runs the chosen subcommand.
    pub fn run(&self) -> CliResult<()> {
        match &self.command {
            Command::Learn(args) => learn::run(args),
            Command::Adapt(args) => adapt::run(args),
            Command::Inspect(args) => inspect::run(args),
            Command::Plot(args) => plot::run(args),
            Command::Demo(args) => demo::run(args),
            Command::Push(args) => push::run(args),
            Command::Run(args) => run::run(args),
            Command::Stop(args) => control::run(args, teachonce_core::wire::Request::Stop),
            Command::Pause(args) => control::run(args, teachonce_core::wire::Request::Pause),
            Command::Resume(args) => control::run(args, teachonce_core::wire::Request::Resume),
            Command::Status(args) => status::run(args),
            Command::Limits(args) => limits::run(args),
            Command::Select(args) => select::run(args),
            Command::Eval(args) => eval::run(args),
            Command::Synth(args) => synth::run(args),
            Command::Import(args) => import::run(args),
            Command::Check(args) => check::run(args),
            Command::Robots(args) => robots::run(args),
        }
    }
}

/// The learning thresholds `learn` and `eval` take.
#[derive(clap::Args, Debug, Clone, Copy, Default)]
pub struct Thresholds {
    /// Override the hull radius rule d_max = min(2 s_max, o_min), metres.
    #[arg(long)]
    pub d_max: Option<f64>,
    /// Override the blend radius rule d_blend = min(1.5 d_max, o_min), metres.
    #[arg(long)]
    pub d_blend: Option<f64>,
    /// Core around each object that always stays rigid with it, in multiples of its radius [default: 1].
    #[arg(long)]
    pub core_scale: Option<f64>,
    /// Learn the recording as it is: no merging of repeated samples, no smoothing.
    #[arg(long)]
    pub no_condition: bool,
    /// How far conditioning may move a recorded position, millimetres [default: 1].
    #[arg(long, conflicts_with = "no_condition")]
    pub condition_tolerance_mm: Option<f64>,
    /// How far conditioning may turn a recorded orientation, radians [default: 0.01].
    #[arg(long, conflicts_with = "no_condition")]
    pub condition_tolerance_rad: Option<f64>,
    /// Conditioning thins a dense recording (e.g. a 1 kHz robot log) to samples at
    /// least this far apart, milliseconds, where the path stays within the
    /// tolerances without the others; 0 keeps every sample [default: 5].
    #[arg(long, conflicts_with = "no_condition")]
    pub condition_min_step_ms: Option<f64>,
}

impl Thresholds {
    /// As learning options.
    pub fn options(&self) -> LearnOptions {
        LearnOptions {
            d_max: self.d_max,
            d_blend: self.d_blend,
            core_scale: self.core_scale,
            no_condition: self.no_condition,
            condition_tolerance_mm: self.condition_tolerance_mm,
            condition_tolerance_rad: self.condition_tolerance_rad,
            condition_min_step_ms: self.condition_min_step_ms,
            require_name: Vec::new(),
        }
    }
}

/// The `--json` output of a command: one pretty-printed JSON value on stdout.
pub fn print_json(value: &impl serde::Serialize) -> CliResult<()> {
    let text = serde_json::to_string_pretty(value).map_err(crate::error::CliError::from_display)?;
    println!("{text}");
    Ok(())
}

/// Prints each warning on stderr, or, under `strict`, refuses with the first
/// (after printing all), so that nothing is written.
pub fn report_warnings(warnings: &[crate::plausibility::Warning], strict: bool) -> CliResult<()> {
    for w in warnings {
        eprintln!("teachonce: warning: {w}");
    }
    match strict_refusal(warnings) {
        Some(refusal) if strict => Err(refusal),
        _ => Ok(()),
    }
}

/// The error `--strict` refuses `warnings` with: the first, and how many there are
/// (`None` without a warning).
pub fn strict_refusal(warnings: &[crate::plausibility::Warning]) -> Option<crate::error::CliError> {
    warnings.first().map(|first| {
        crate::error::CliError(format!(
            "{first} (refused under --strict: {} warning{})",
            warnings.len(),
            if warnings.len() == 1 { "" } else { "s" }
        ))
    })
}

/// How the commands that adapt treat a scene's objects.
#[derive(clap::Args, Debug, Clone, Copy, Default)]
pub struct ObjectsArgs {
    /// Refuse a scene object of a kind the program does not use (the behaviour before
    /// behaviors) instead of ignoring it with a note.
    #[arg(long)]
    pub strict_objects: bool,
}

/// The reproduction model the commands that adapt take.
// The field docs are clap's help text, where `[default]` is meant literally.
#[allow(rustdoc::broken_intra_doc_links)]
#[derive(clap::Args, Debug, Clone, Copy, Default)]
pub struct Model {
    /// Transfer model (default: two-frame, chosen by measurement; see README).
    #[arg(long, value_enum)]
    pub transfer: Option<TransferArg>,
    /// Blend between transfer and object near the hulls [default: off; `paper` with --paper].
    #[arg(long, value_enum)]
    pub blend: Option<BlendArg>,
    /// Two-frame window: `tight` (the transfer only), `widest` (up to the objects'
    /// cores) [default], or a ratio R > 1: only as wide as needed to keep the added
    /// speed within (R - 1) x the demonstrated peaks.
    #[arg(long, value_parser = parse_window)]
    pub window: Option<TransferWindow>,
    /// Map of the start frame f_0 (the head of a task, all of a task in free space):
    /// `rigid` (the paper's: the task turns with the tool's grip) or `turn[=S]`:
    /// positions move with the start and turn about up by S x the change of direction
    /// start -> next object plus (1 - S) x that object's own turn, in free space they
    /// only translate; `turn` is `turn=0` [default: turn=0: the object's turn only,
    /// the two-frame transfer already turns a straight approach toward where the
    /// object went].
    #[arg(long, value_parser = parse_start)]
    pub start: Option<StartMapping>,
    /// The paper exactly: --transfer stretch --blend paper --start rigid.
    #[arg(long, conflicts_with_all = ["transfer", "blend", "window", "start"])]
    pub paper: bool,
}

impl Model {
    /// The core's configuration: the defaults, or the paper's, with the overrides.
    pub fn config(&self) -> AdaptConfig {
        if self.paper {
            return AdaptConfig::PAPER;
        }
        let default = AdaptConfig::default();
        AdaptConfig {
            transfer: self.transfer.map_or(default.transfer, Into::into),
            blend: self.blend.map_or(default.blend, Into::into),
            window: self.window.unwrap_or(default.window),
            start: self.start.unwrap_or(default.start),
        }
    }
}

/// Parses `--window`.
fn parse_window(text: &str) -> Result<TransferWindow, String> {
    match text {
        "tight" => Ok(TransferWindow::Tight),
        "widest" => Ok(TransferWindow::Widest),
        _ => match text.parse::<f32>() {
            Ok(r) if r.is_finite() && r > 1.0 => {
                Ok(TransferWindow::SpeedBounded { speed_ratio: r })
            }
            _ => Err(format!(
                "`{text}` is not `tight`, `widest` or a speed ratio > 1 such as 2"
            )),
        },
    }
}

/// Parses `--start`.
fn parse_start(text: &str) -> Result<StartMapping, String> {
    if text == "rigid" {
        return Ok(StartMapping::Rigid);
    }
    let share = match text {
        "turn" => Some(0.0),
        _ => text
            .strip_prefix("turn=")
            .and_then(|s| s.parse::<f32>().ok())
            .filter(|s| (0.0..=1.0).contains(s)),
    };
    share
        .map(|heading_share| StartMapping::TurnWithNext { heading_share })
        .ok_or(format!(
            "`{text}` is not `rigid`, `turn` or `turn=S` with S from 0 to 1"
        ))
}

/// `--transfer`.
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransferArg {
    /// The paper's: rigid with the transfer frame, stretched along it.
    Stretch,
    /// Mapped by both neighbouring frames: positions by spatial progress, orientations evenly in time.
    TwoFrame,
}

/// `--blend`.
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlendArg {
    /// No blending.
    Off,
    /// The paper's sigmoid.
    Paper,
    /// The paper's sigmoid rescaled to hit 0 and 1 exactly.
    Normalised,
}

impl From<TransferArg> for TransferModel {
    fn from(t: TransferArg) -> Self {
        match t {
            TransferArg::Stretch => TransferModel::Stretch,
            TransferArg::TwoFrame => TransferModel::TwoFrame,
        }
    }
}

impl From<BlendArg> for BlendShape {
    fn from(b: BlendArg) -> Self {
        match b {
            BlendArg::Off => BlendShape::Off,
            BlendArg::Paper => BlendShape::PaperSigmoid,
            BlendArg::Normalised => BlendShape::NormalisedSigmoid,
        }
    }
}
