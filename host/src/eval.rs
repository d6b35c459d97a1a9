//! `teachonce eval`: the paper's pairwise cross validation (Sec. IV) over a
//! directory of demonstrations `NAME.csv` with scenes `NAME.scene.json`: for every
//! ordered pair (A, B), learn from A, adapt to B's start (its first sample) and
//! objects, and compare with B by MSD and R^2 (`metrics`).

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use teachonce_core::{adapt, AdaptConfig};

use crate::bridge::{demo_samples, scene_objects, CliError, CliResult, HostProgram};
use crate::commands::{learn_parsed, LearnOptions};
use crate::demo_csv::{read_demo, Demo};
use crate::metrics::{similarity, Similarity};
use crate::scene::read_scene;

/// One demonstration of a task, learned.
struct Case {
    demo: Demo,
    objects: Vec<teachonce_core::SceneObject>,
    program: Box<HostProgram>,
}

/// Results of one task under one model.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TaskResult {
    /// Directory name.
    pub task: String,
    /// Model label.
    pub model: String,
    /// Ordered pairs A != B compared.
    pub pairs: usize,
    /// Pairs where adaptation failed (counted, not hidden).
    pub failed: usize,
    /// Mean MSD over the pairs, metres.
    pub mean_msd: f64,
    /// Median MSD, metres.
    pub median_msd: f64,
    /// Mean R^2.
    pub mean_r2: f64,
    /// Share of pairs with R^2 >= 0.7.
    pub share_r2_ge_07: f64,
    /// Every self-mapping gave exactly MSD 0 and R^2 1.
    pub self_mappings_exact: bool,
}

fn load_task(dir: &Path, learn: &LearnOptions) -> CliResult<Vec<Case>> {
    let entries = std::fs::read_dir(dir).map_err(|e| {
        CliError(format!("{}: cannot read the directory: {e}; fix: pass a directory of NAME.csv + NAME.scene.json files", dir.display()))
    })?;
    let mut demos: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    demos.sort();
    let mut cases = Vec::new();
    for demo_path in demos {
        let scene_path = demo_path.with_extension("scene.json");
        if !scene_path.exists() {
            continue;
        }
        let demo = read_demo(&demo_path).map_err(CliError::from_display)?;
        let scene = read_scene(&scene_path).map_err(CliError::from_display)?;
        let objects = scene_objects(&scene_path, &scene)?;
        let learned = learn_parsed(&demo, &demo_path, &scene, &scene_path, learn)?;
        cases.push(Case {
            demo,
            objects,
            program: learned.program,
        });
    }
    if cases.len() < 2 {
        return Err(CliError(format!(
            "{}: fewer than two demonstrations with a scene (NAME.csv + NAME.scene.json); fix: point eval at a task directory",
            dir.display()
        )));
    }
    Ok(cases)
}

/// Learn from `a`, adapt to `b`'s start and objects, compare with `b`.
fn compare(a: &Case, b: &Case, config: &AdaptConfig) -> Option<Similarity> {
    let start = demo_samples(&b.demo).first()?.pose;
    let adapted = adapt(&a.program, &start, &b.objects, config).ok()?;
    let mut reproduced = Vec::with_capacity(adapted.len());
    for j in 0..adapted.len() {
        reproduced.push(adapted.sample(j).ok()?.pose.position.map(f64::from));
    }
    // Compare in the f32 values both sides went through, so self-mappings are exact.
    let reference: Vec<[f64; 3]> = demo_samples(&b.demo)
        .iter()
        .map(|s| s.pose.position.map(f64::from))
        .collect();
    Some(similarity(&reproduced, &reference))
}

/// Runs the cross validation of one task under each model.
pub fn eval_task(
    dir: &Path,
    learn: &LearnOptions,
    models: &[(String, AdaptConfig)],
    progress: &ProgressBar,
) -> CliResult<Vec<TaskResult>> {
    let cases = load_task(dir, learn)?;
    let task = dir.file_name().map_or_else(
        || dir.display().to_string(),
        |s| s.to_string_lossy().into_owned(),
    );
    let n = cases.len();
    let mut results = Vec::new();
    for (label, config) in models {
        progress.set_message(format!("{task} {label}"));
        let self_exact = cases
            .iter()
            .all(|c| compare(c, c, config) == Some(Similarity { msd: 0.0, r2: 1.0 }));
        // Rows of the pair matrix, split over the cores.
        let threads = std::thread::available_parallelism()
            .map_or(1, |p| p.get())
            .min(n);
        let rows: Vec<Vec<Option<Similarity>>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..threads)
                .map(|t| {
                    let cases = &cases;
                    scope.spawn(move || {
                        (t..n)
                            .step_by(threads)
                            .map(|i| {
                                let row: Vec<_> = (0..n)
                                    .filter(|&k| k != i)
                                    .map(|k| compare(&cases[i], &cases[k], config))
                                    .collect();
                                progress.inc(row.len() as u64);
                                (i, row)
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            let mut rows = vec![Vec::new(); n];
            for h in handles {
                for (i, row) in h.join().unwrap_or_default() {
                    rows[i] = row;
                }
            }
            rows
        });
        let all: Vec<Option<Similarity>> = rows.into_iter().flatten().collect();
        let ok: Vec<Similarity> = all.iter().flatten().copied().collect();
        let mut msds: Vec<f64> = ok.iter().map(|s| s.msd).collect();
        msds.sort_by(f64::total_cmp);
        let count = ok.len().max(1) as f64;
        results.push(TaskResult {
            task: task.clone(),
            model: label.clone(),
            pairs: all.len(),
            failed: all.len() - ok.len(),
            mean_msd: msds.iter().sum::<f64>() / count,
            median_msd: msds.get(msds.len() / 2).copied().unwrap_or(0.0),
            mean_r2: ok.iter().map(|s| s.r2).sum::<f64>() / count,
            share_r2_ge_07: ok.iter().filter(|s| s.r2 >= 0.7).count() as f64 / count,
            self_mappings_exact: self_exact,
        });
    }
    Ok(results)
}

/// `teachonce eval`.
pub fn eval_command(
    dirs: &[PathBuf],
    learn: &LearnOptions,
    models: &[(String, AdaptConfig)],
    json: bool,
) -> CliResult<()> {
    let progress = ProgressBar::new(0);
    progress.set_style(
        ProgressStyle::with_template("{msg:20} [{bar:40}] {pos}/{len} pairs ({eta})")
            .map_err(CliError::from_display)?
            .progress_chars("=> "),
    );
    let mut results = Vec::new();
    for dir in dirs {
        // Pairs are known once the directory is listed; count them up front for the bar.
        let files = std::fs::read_dir(dir)
            .map(|e| {
                e.filter_map(|e| e.ok())
                    .filter(|e| e.path().to_string_lossy().ends_with(".scene.json"))
                    .count()
            })
            .unwrap_or(0) as u64;
        progress.inc_length(files * files.saturating_sub(1) * models.len() as u64);
        results.extend(eval_task(dir, learn, models, &progress)?);
    }
    progress.finish_and_clear();
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&results).map_err(CliError::from_display)?
        );
        return Ok(());
    }
    println!(
        "{:<12} {:<22} {:>6} {:>6} {:>10} {:>10} {:>8} {:>9} {:>10}",
        "task", "model", "pairs", "failed", "mean MSD", "median", "mean R2", "R2>=0.7", "self 0/1"
    );
    for r in &results {
        println!(
            "{:<12} {:<22} {:>6} {:>6} {:>10.4} {:>10.4} {:>8.3} {:>8.1}% {:>10}",
            r.task,
            r.model,
            r.pairs,
            r.failed,
            r.mean_msd,
            r.median_msd,
            r.mean_r2,
            100.0 * r.share_r2_ge_07,
            if r.self_mappings_exact {
                "exact"
            } else {
                "NOT EXACT"
            }
        );
    }
    println!("MSD is the paper's mean distance in metres (Sec. IV-A); R2 its correlation over 3-D positions.");
    Ok(())
}
