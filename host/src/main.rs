//! `teachonce`: teach a robot a task from one demonstration and adapt it to new
//! object poses. See `teachonce --help` and the README.
#![deny(unsafe_code)]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use teachonce::bridge::CliResult;
use teachonce::commands::{self, AdaptOptions, LearnOptions};
use teachonce_core::{AdaptConfig, BlendShape, TransferModel, TransferWindow};

/// One-shot robot programming by demonstration: learn a task from one guided
/// demonstration, adapt it to new positions and orientations of the objects.
///
/// Units: metres, seconds. Quaternions: unit, scalar first (w, x, y, z) in every
/// file teachonce writes; demonstrations may use `qx,qy,qz,qw` columns too.
/// Poses are in the robot base (world) frame, z up.
#[derive(Parser, Debug)]
#[command(name = "teachonce", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Learn a program from one demonstration and the objects of its scene.
    ///
    /// The scene's objects are the demonstration's frames; f_0 is the first sample.
    Learn {
        /// Demonstration CSV: header `t,x,y,z,qw,qx,qy,qz[,gripper]`, seconds and metres.
        demo: PathBuf,
        /// Scene JSON with the objects during the demonstration.
        #[arg(long)]
        scene: PathBuf,
        /// Program file to write.
        #[arg(short, long)]
        output: PathBuf,
        #[command(flatten)]
        thresholds: Thresholds,
    },
    /// Adapt a program to a new scene and write the trajectory as CSV.
    ///
    /// Prints the peak linear and angular speed and acceleration of the result
    /// against the demonstration's.
    Adapt {
        /// Program file written by `teachonce learn`.
        program: PathBuf,
        /// New scene JSON (`start` = the robot's current tool pose; optional).
        #[arg(long)]
        scene: PathBuf,
        /// Output CSV: `t,x,y,z,qw,qx,qy,qz[,gripper],segment`.
        #[arg(short, long)]
        output: PathBuf,
        /// Resample to this rate (Hz); without it, one row per demonstrated sample.
        #[arg(long, allow_negative_numbers = true)]
        rate: Option<f64>,
        #[command(flatten)]
        model: Model,
    },
    /// Show a program's frames, segments, thresholds and sizes.
    Inspect {
        /// Program file.
        program: PathBuf,
        /// Also adapt to these scenes and report peak speeds against the demonstration.
        #[arg(long)]
        scene: Vec<PathBuf>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        model: Model,
    },
    /// Plot the demonstration and its reproductions (top and side view) as SVG.
    Plot {
        /// Program file.
        program: PathBuf,
        /// New scenes to reproduce in (repeatable).
        #[arg(long)]
        scene: Vec<PathBuf>,
        /// SVG file to write.
        #[arg(short, long)]
        output: PathBuf,
        #[command(flatten)]
        model: Model,
    },
    /// Quickstart: generate a pick-and-place demonstration, learn it, adapt it to
    /// new scenes, write CSVs and an SVG plot.
    Demo {
        /// Directory to write into (created if missing).
        #[arg(long, default_value = "teachonce-demo")]
        out: PathBuf,
        #[command(flatten)]
        model: Model,
    },
    /// Upload a program into a slot of a device (or of teachonce-firmware-sim).
    ///
    /// The upload goes to the slot's inactive copy and becomes active only when the
    /// device has verified it (length, CRC-32, signature, content).
    Push {
        /// Program file written by `teachonce learn` (with --trajectory: an adapted CSV).
        program: PathBuf,
        #[command(flatten)]
        link: DeviceLink,
        /// Program slot on the device.
        #[arg(long, default_value_t = 0)]
        slot: u8,
        /// Sign with this pre-shared key (a file of 16 to 64 raw bytes).
        #[arg(long)]
        key: Option<PathBuf>,
        /// PROGRAM is an adapted trajectory CSV for plain playback.
        #[arg(long)]
        trajectory: bool,
    },
    /// Start a slot's program on a device with a new scene and record the setpoints.
    ///
    /// Writes the setpoint telemetry as CSV with the columns of `adapt`.
    Run {
        #[command(flatten)]
        link: DeviceLink,
        /// Program slot on the device.
        #[arg(long, default_value_t = 0)]
        slot: u8,
        /// New scene JSON (`start` = the robot's current tool pose; optional).
        #[arg(long)]
        scene: PathBuf,
        /// Output CSV: `t,x,y,z,qw,qx,qy,qz[,gripper],segment`.
        #[arg(short, long)]
        output: PathBuf,
        /// Telemetry rate (Hz); must divide the device's control rate.
        #[arg(long, default_value_t = 100.0)]
        telemetry_rate: f64,
        #[command(flatten)]
        model: Model,
    },
    /// Pairwise cross validation over task directories (NAME.csv + NAME.scene.json).
    Eval {
        /// Task directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Transfer models to evaluate (repeatable); default: both.
        #[arg(long, value_enum)]
        transfer: Vec<TransferArg>,
        /// Blend shape (default: the model's default: off for two-frame, paper for stretch).
        #[arg(long, value_enum)]
        blend: Option<BlendArg>,
        /// Two-frame window (see `adapt --help`).
        #[arg(long, value_parser = parse_window)]
        window: Option<TransferWindow>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        thresholds: Thresholds,
    },
    /// Generate the paper's experiment series (synthetic, not human data) for `eval`.
    #[command(long_about = teachonce::series::HELP)]
    Synth {
        /// Series: S1..S7, T3..T5, or a list such as S1,S3,T4.
        #[arg(long, value_name = "LIST")]
        series: String,
        /// Directory to write into (task subdirectories T1..T5 are created).
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        /// Seed of all variation; the same seed gives the same files.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

#[derive(clap::Args, Debug)]
struct DeviceLink {
    /// Serial port (a tty, or the pseudo-terminal teachonce-firmware-sim prints).
    #[arg(long)]
    port: Option<PathBuf>,
    /// Baud rate of --port (unchanged if not given).
    #[arg(long)]
    baud: Option<u32>,
    /// TCP address of the device, HOST:PORT.
    #[arg(long)]
    tcp: Option<String>,
    /// CAN bus: `sim:HOST:PORT` (teachonce-firmware-sim's bus) or `socketcan:IFACE`.
    #[arg(long)]
    can: Option<String>,
    /// CAN node id of the device (1..=127).
    #[arg(long, default_value_t = 1)]
    node: u8,
    /// Use CAN FD frames (64 bytes).
    #[arg(long)]
    fd: bool,
    /// Reply timeout per transmission, milliseconds.
    #[arg(long, default_value_t = 1000)]
    timeout_ms: u64,
    /// Transmissions per request before giving up.
    #[arg(long, default_value_t = 8)]
    tries: u8,
}

impl DeviceLink {
    fn options(&self) -> teachonce::device::LinkOptions {
        teachonce::device::LinkOptions {
            port: self.port.clone(),
            baud: self.baud,
            tcp: self.tcp.clone(),
            can: self.can.clone(),
            node: self.node,
            fd: self.fd,
            timeout_ms: self.timeout_ms,
            tries: self.tries,
        }
    }
}

#[derive(clap::Args, Debug)]
struct Thresholds {
    /// Override the hull radius rule d_max = min(2 s_max, o_min), metres.
    #[arg(long)]
    d_max: Option<f64>,
    /// Override the blend radius rule d_blend = min(1.5 d_max, o_min), metres.
    #[arg(long)]
    d_blend: Option<f64>,
    /// Core around each object that always stays rigid with it, in multiples of its radius [default: 1].
    #[arg(long)]
    core_scale: Option<f64>,
}

impl Thresholds {
    fn options(&self) -> LearnOptions {
        LearnOptions {
            d_max: self.d_max,
            d_blend: self.d_blend,
            core_scale: self.core_scale,
        }
    }
}

#[derive(clap::Args, Debug, Clone, Copy)]
struct Model {
    /// Transfer model (default: two-frame, chosen by measurement; see README).
    #[arg(long, value_enum)]
    transfer: Option<TransferArg>,
    /// Blend between transfer and object near the hulls [default: off; `paper` with --paper].
    #[arg(long, value_enum)]
    blend: Option<BlendArg>,
    /// Two-frame window: `tight` (the transfer only), `widest` (up to the objects'
    /// cores) [default], or a ratio R > 1: only as wide as needed to keep the added
    /// speed within (R - 1) x the demonstrated peaks.
    #[arg(long, value_parser = parse_window)]
    window: Option<TransferWindow>,
    /// The paper exactly: --transfer stretch --blend paper.
    #[arg(long, conflicts_with_all = ["transfer", "blend", "window"])]
    paper: bool,
}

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

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum TransferArg {
    /// The paper's: rigid with the transfer frame, stretched along it.
    Stretch,
    /// Mapped by both neighbouring frames: positions by spatial progress, orientations evenly in time.
    TwoFrame,
}

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum BlendArg {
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

impl Model {
    fn config(&self) -> AdaptConfig {
        if self.paper {
            return AdaptConfig::PAPER;
        }
        let default = AdaptConfig::default();
        AdaptConfig {
            transfer: self.transfer.map_or(default.transfer, Into::into),
            blend: self.blend.map_or(default.blend, Into::into),
            window: self.window.unwrap_or(default.window),
        }
    }
}

fn run(cli: Cli) -> CliResult<()> {
    match cli.command {
        Command::Learn {
            demo,
            scene,
            output,
            thresholds,
        } => commands::learn_command(&demo, &scene, &output, &thresholds.options()),
        Command::Adapt {
            program,
            scene,
            output,
            rate,
            model,
        } => commands::adapt_command(
            &program,
            &scene,
            &output,
            &AdaptOptions {
                config: model.config(),
                rate,
            },
        ),
        Command::Inspect {
            program,
            scene,
            json,
            model,
        } => commands::inspect_command(&program, &scene, &model.config(), json),
        Command::Plot {
            program,
            scene,
            output,
            model,
        } => teachonce::plot::plot_command(&program, &scene, &output, &model.config()),
        Command::Push {
            program,
            link,
            slot,
            key,
            trajectory,
        } => teachonce::device::push_command(
            &program,
            &link.options(),
            slot,
            key.as_deref(),
            trajectory,
        ),
        Command::Run {
            link,
            slot,
            scene,
            output,
            telemetry_rate,
            model,
        } => teachonce::device::run_command(
            &link.options(),
            slot,
            &scene,
            &output,
            telemetry_rate,
            model.config(),
        ),
        Command::Demo { out, model } => teachonce::quickstart::demo_command(&out, &model.config()),
        Command::Synth {
            series,
            output,
            seed,
        } => teachonce::series::synth_command(&series, &output, seed),
        Command::Eval {
            dirs,
            transfer,
            blend,
            window,
            json,
            thresholds,
        } => {
            let transfers = if transfer.is_empty() {
                vec![TransferArg::TwoFrame, TransferArg::Stretch]
            } else {
                transfer
            };
            let models: Vec<(String, AdaptConfig)> = transfers
                .into_iter()
                .map(|t| {
                    let label = t
                        .to_possible_value()
                        .map_or("?".into(), |v| v.get_name().to_string());
                    let base = match t {
                        TransferArg::Stretch => AdaptConfig::PAPER,
                        TransferArg::TwoFrame => AdaptConfig::default(),
                    };
                    let config = AdaptConfig {
                        transfer: t.into(),
                        blend: blend.map_or(base.blend, Into::into),
                        window: window.unwrap_or(base.window),
                    };
                    (label, config)
                })
                .collect();
            teachonce::eval::eval_command(&dirs, &thresholds.options(), &models, json)
        }
    }
}

fn main() -> ExitCode {
    let result = run(Cli::parse());
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("teachonce: error: {e}");
            ExitCode::FAILURE
        }
    }
}
