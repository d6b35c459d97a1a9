//! `teachonce demo`: the quickstart. Generates the bundled pick-and-place
//! demonstration (`synth`), then runs exactly what a user runs: learn from the
//! files, adapt to a few new scenes, write CSVs and one SVG plot.

use std::path::{Path, PathBuf};

use teachonce_core::AdaptConfig;

use crate::atomic::write_atomic;
use crate::bridge::{CliError, CliResult};
use crate::commands::{adapt_command, learn_command, AdaptOptions, LearnOptions};
use crate::scene::format_scene;
use crate::synth::{format_demo_csv, PickPlace};

fn write(path: &Path, text: &str) -> CliResult<()> {
    write_atomic(path, text.as_bytes()).map_err(|e| crate::commands::write_error(path, &e))
}

/// `teachonce demo --out DIR`.
pub fn demo_command(out: &Path, config: &AdaptConfig) -> CliResult<()> {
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
    write(&demo_path, &format_demo_csv(&generator.demonstration()))?;
    write(&scene_path, &format_scene(&generator.scene()))?;
    println!(
        "wrote {}: a generated pick-and-place demonstration (cube -> pad, with gripper)",
        demo_path.display()
    );
    println!(
        "wrote {}: its scene (start, cube, pad)",
        scene_path.display()
    );
    learn_command(
        &demo_path,
        &scene_path,
        &program_path,
        &LearnOptions::default(),
    )?;

    let mut scenes: Vec<PathBuf> = Vec::new();
    for (name, scene) in generator.new_scenes() {
        let path = out.join(format!("scene-{name}.json"));
        write(&path, &format_scene(&scene))?;
        let adapted = out.join(format!("adapted-{name}.csv"));
        println!("wrote {}: new scene `{name}`", path.display());
        adapt_command(
            &program_path,
            &path,
            &adapted,
            &AdaptOptions {
                config: *config,
                rate: None,
            },
        )?;
        scenes.push(path);
    }
    let plot_path = out.join("plot.svg");
    crate::plot::plot_command(&program_path, &scenes, &plot_path, config)?;
    println!(
        "next: open {} in a browser; try `teachonce inspect {}`",
        plot_path.display(),
        program_path.display()
    );
    Ok(())
}
