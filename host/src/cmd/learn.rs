//! `teachonce learn`: a program from one demonstration and its scene.

use std::path::{Path, PathBuf};

use super::inspect::segments_json;
use super::{report_warnings, Thresholds};
use crate::atomic::write_atomic;
use crate::error::{write_error, CliError, CliResult};
use crate::explain::segment_label;
use crate::pipeline::{learn_files, LearnOptions};

/// Arguments of `teachonce learn`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Demonstration CSV: header `t,x,y,z,qw,qx,qy,qz[,gripper]`, seconds and metres.
    pub demo: PathBuf,
    /// Scene JSON with the objects during the demonstration.
    #[arg(long)]
    pub scene: PathBuf,
    /// Program file to write.
    #[arg(short, long)]
    pub output: PathBuf,
    /// The learning thresholds.
    #[command(flatten)]
    pub thresholds: Thresholds,
    /// Refuse (exit 1, nothing written) when a plausibility check warns.
    #[arg(long)]
    pub strict: bool,
    /// The frame of the scene object named so takes only an object of that name in
    /// a new scene (by default any object of its kind, the same name preferred).
    /// Repeatable.
    #[arg(long, value_name = "FRAME_NAME")]
    pub require_name: Vec<String>,
    /// Print one JSON object (what was written, the conditioning, the segments, the
    /// warnings) instead of the text lines.
    #[arg(long)]
    pub json: bool,
}

/// `teachonce learn`.
pub fn run(args: &Args) -> CliResult<()> {
    crate::atomic::check_output(&args.output, &[&args.demo, &args.scene])
        .map_err(|e| CliError(e.to_string()))?;
    learn(
        &args.demo,
        &args.scene,
        &args.output,
        &LearnOptions {
            require_name: args.require_name.clone(),
            ..args.thresholds.options()
        },
        args.strict,
        args.json,
    )
}

/// Learns from `demo_path` and `scene_path`, writes the program to `out` and
/// prints its segments (as one JSON object with `json`).
pub fn learn(
    demo_path: &Path,
    scene_path: &Path,
    out: &Path,
    options: &LearnOptions,
    strict: bool,
    json: bool,
) -> CliResult<()> {
    let learned = learn_files(demo_path, scene_path, options)?;
    report_warnings(&learned.warnings, strict)?;
    write_atomic(out, &learned.bytes).map_err(|e| write_error(out, &e))?;
    let p = &learned.program;
    if json {
        let value = serde_json::json!({
            "output": out.display().to_string(),
            "samples": p.samples().len(),
            "frames": p.frames().len(),
            "segments": segments_json(p),
            "bytes": learned.bytes.len(),
            "conditioned": !options.no_condition,
            "conditioning": learned.condition,
            "warnings": learned.warnings.iter().map(ToString::to_string).collect::<Vec<_>>(),
        });
        return super::print_json(&value);
    }
    println!(
        "wrote {}: {} samples, {} frames, {} segments, {} bytes",
        out.display(),
        p.samples().len(),
        p.frames().len(),
        p.segments().len(),
        learned.bytes.len()
    );
    let c = &learned.condition;
    if options.no_condition {
        println!("  not conditioned (--no-condition): the recording as it is");
    } else {
        println!(
            "  conditioned: {} of {} samples were repeats (merged), {} thinned (closer than the minimum step); the stored path stays within {:.3} mm and {:.4} rad of the recording, times moved <= {:.1} ms; longest clock step {:.3} s (sample {})",
            c.merged,
            c.samples_in,
            c.thinned(),
            c.max_position_deviation * 1e3,
            c.max_orientation_deviation,
            c.max_time_shift * 1e3,
            c.longest_step,
            c.longest_step_at,
        );
    }
    for (k, seg) in p.segments().iter().enumerate() {
        println!(
            "  segment {k}: samples {}..={}: {}",
            seg.first,
            seg.last,
            segment_label(p.frames(), &seg.kind)
        );
    }
    Ok(())
}
