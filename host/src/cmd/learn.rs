//! `teachonce learn`: a program from one demonstration and its scene.

use std::path::{Path, PathBuf};

use super::Thresholds;
use crate::atomic::write_atomic;
use crate::error::{write_error, CliResult};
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
}

/// `teachonce learn`.
pub fn run(args: &Args) -> CliResult<()> {
    learn(
        &args.demo,
        &args.scene,
        &args.output,
        &args.thresholds.options(),
    )
}

/// Learns from `demo_path` and `scene_path`, writes the program to `out` and
/// prints its segments.
pub fn learn(
    demo_path: &Path,
    scene_path: &Path,
    out: &Path,
    options: &LearnOptions,
) -> CliResult<()> {
    let learned = learn_files(demo_path, scene_path, options)?;
    write_atomic(out, &learned.bytes).map_err(|e| write_error(out, &e))?;
    let p = &learned.program;
    println!(
        "wrote {}: {} samples, {} frames, {} segments, {} bytes",
        out.display(),
        p.samples().len(),
        p.frames().len(),
        p.segments().len(),
        learned.bytes.len()
    );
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
