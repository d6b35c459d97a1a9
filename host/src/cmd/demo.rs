//! `teachonce demo`: the quickstart. Generates the bundled pick-and-place
//! demonstration (`synth`), then runs exactly what a user runs: learn from the
//! files, adapt to a few new scenes, write CSVs and one SVG plot.

use std::path::{Path, PathBuf};

use super::adapt::adapt;
use super::learn::learn;
use super::plot::{plot, PlotOptions};
use super::Model;
use crate::atomic::write_atomic;
use crate::error::{write_error, CliError, CliResult};
use crate::format::demo_csv::format_demo;
use crate::format::scene::format_scene;
use crate::generate::pick_place::PickPlace;
use crate::pipeline::{AdaptOptions, LearnOptions, Scaling};

/// Arguments of `teachonce demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Directory to write into (created if missing).
    #[arg(long, default_value = "teachonce-demo")]
    pub out: PathBuf,
    /// The transfer model and the blend.
    #[command(flatten)]
    pub model: Model,
}

fn write(path: &Path, text: &str) -> CliResult<()> {
    write_atomic(path, text.as_bytes()).map_err(|e| write_error(path, &e))
}

/// `teachonce demo --out DIR`.
pub fn run(args: &Args) -> CliResult<()> {
    let (out, config) = (&args.out, &args.model.config());
    std::fs::create_dir_all(out).map_err(|e| {
        CliError(format!(
            "{}: cannot create the directory: {e}; fix: choose a writable --out",
            out.display()
        ))
    })?;
    let generator = PickPlace::default();
    let demo_path = out.join("demo.csv");
    let scene_path = out.join("scene.json");
    let program_path = out.join("pick-place.teach");
    write(&demo_path, &format_demo(&generator.demonstration()))?;
    write(&scene_path, &format_scene(&generator.scene()))?;
    println!(
        "wrote {}: a generated pick-and-place demonstration (cube -> pad, with gripper)",
        demo_path.display()
    );
    println!(
        "wrote {}: its scene (start, cube, pad)",
        scene_path.display()
    );
    learn(
        &demo_path,
        &scene_path,
        &program_path,
        &LearnOptions::default(),
        false,
        false,
    )?;

    let mut scenes: Vec<PathBuf> = Vec::new();
    for (name, scene) in generator.new_scenes() {
        let path = out.join(format!("scene-{name}.json"));
        write(&path, &format_scene(&scene))?;
        let adapted = out.join(format!("adapted-{name}.csv"));
        println!("wrote {}: new scene `{name}`", path.display());
        adapt(
            &program_path,
            &path,
            &adapted,
            &AdaptOptions {
                config: *config,
                rate: None,
                strict_objects: false,
                scaling: Some(Scaling::default()),
                joint_check: Default::default(),
            },
            false,
            false,
        )?;
        scenes.push(path);
    }
    let plot_path = out.join("plot.svg");
    plot(
        &program_path,
        &scenes,
        &plot_path,
        &PlotOptions {
            config: *config,
            scaling: Some(Scaling::default()),
            ..PlotOptions::default()
        },
    )?;
    println!(
        "next: open {} in a browser; try `teachonce inspect {}`",
        plot_path.display(),
        program_path.display()
    );
    Ok(())
}
