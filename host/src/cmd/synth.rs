//! `teachonce synth`: the paper's experiment series, generated, as files for `eval`.

use std::path::PathBuf;

use crate::atomic::write_atomic;
use crate::error::{write_error, CliError, CliResult};
use crate::format::demo_csv::format_demo;
use crate::format::scene::format_scene;
use crate::generate::series::{file_stem, generate, parse_series_list, DEMOS_PER_SERIES, RATE_HZ};

/// Arguments of `teachonce synth`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Series: S1..S7, T3..T5, or a list such as S1,S3,T4.
    #[arg(long, value_name = "LIST")]
    pub series: String,
    /// Directory to write into (task subdirectories T1..T5 are created).
    #[arg(short, long, value_name = "DIR")]
    pub output: PathBuf,
    /// Seed of all variation; the same seed gives the same files.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `teachonce synth --series LIST -o DIR [--seed N]`.
pub fn run(args: &Args) -> CliResult<()> {
    let (list, out, seed) = (&args.series, &args.output, args.seed);
    let series = parse_series_list(list).map_err(|e| {
        CliError(format!(
            "--series {list}: {e}; fix: e.g. --series S1..S7 or --series T3..T5"
        ))
    })?;
    for s in &series {
        let dir = out.join(s.task());
        std::fs::create_dir_all(&dir).map_err(|e| {
            CliError(format!(
                "{}: cannot create the directory: {e}; fix: choose a writable -o DIR",
                dir.display()
            ))
        })?;
        let (mut shortest, mut longest, mut samples) = (f64::INFINITY, 0.0f64, 0usize);
        for index in 0..DEMOS_PER_SERIES {
            let g = generate(*s, seed, index);
            let stem = file_stem(*s, index);
            let csv = dir.join(format!("{stem}.csv"));
            let scene = dir.join(format!("{stem}.scene.json"));
            write_atomic(&csv, format_demo(&g.demo).as_bytes())
                .map_err(|e| write_error(&csv, &e))?;
            write_atomic(&scene, format_scene(&g.scene).as_bytes())
                .map_err(|e| write_error(&scene, &e))?;
            let t = g.demo.rows.last().map_or(0.0, |r| r.t);
            shortest = shortest.min(t);
            longest = longest.max(t);
            samples += g.demo.rows.len();
        }
        println!(
            "wrote {}/{}_d01..d{:02}.csv + .scene.json: {}, {} ({} demonstrations, {:.1}..{:.1} s, {} samples at {} Hz, with gripper)",
            dir.display(),
            s.tag(),
            DEMOS_PER_SERIES,
            s.tag(),
            s.title(),
            DEMOS_PER_SERIES,
            shortest,
            longest,
            samples,
            RATE_HZ
        );
    }
    let mut tasks: Vec<&str> = series.iter().map(|s| s.task()).collect();
    tasks.dedup();
    println!(
        "synthetic (seed {seed}), not human data: see `teachonce synth --help`; next: teachonce eval {}",
        tasks
            .iter()
            .map(|t| out.join(t).display().to_string())
            .collect::<Vec<_>>()
            .join(" ")
    );
    Ok(())
}
