//! `teachonce eval`: the paper's pairwise cross validation (Sec. IV) over a
//! directory of demonstrations `NAME.csv` with scenes `NAME.scene.json`: for every
//! ordered pair (A, B), learn from A, adapt to B's start (its first sample) and
//! objects, and compare with B by MSD and R^2 (`metrics`).
//!
//! The series tag of a file is the part of its stem before the first `_`
//! (`S1_d01` -> `S1`, RAIL's `u01_d01` -> `u01`). When a task has several series
//! with more than one file each, the pairs are also averaged per (output, input)
//! group like the paper's Tables I-IV: output = A, the demonstration learned from
//! and reproduced; input = B, whose frames are used and whose human trajectory the
//! reproduction is compared with.

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use teachonce_core::{adapt, AdaptConfig, StartMapping, TransferWindow};

use clap::ValueEnum;

use super::{parse_start, parse_window, BlendArg, Thresholds, TransferArg};
use crate::convert::{demo_samples, scene_objects};
use crate::error::{CliError, CliResult};
use crate::format::demo_csv::{read_demo, Demo};
use crate::format::program_file::{HostProgram, HostResources};
use crate::format::scene::read_scene;
use crate::metrics::{similarity, Similarity};
use crate::pipeline::{chosen_objects, learn_parsed, setpoints, LearnOptions};

/// Arguments of `teachonce eval`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Task directories.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Transfer models to evaluate (repeatable); default: both.
    #[arg(long, value_enum)]
    pub transfer: Vec<TransferArg>,
    /// Blend shape (default: the model's default: off for two-frame, paper for stretch).
    #[arg(long, value_enum)]
    pub blend: Option<BlendArg>,
    /// Two-frame window (see `adapt --help`).
    #[arg(long, value_parser = parse_window)]
    pub window: Option<TransferWindow>,
    /// Map of the start frame f_0 (see `adapt --help`) [default: turn; rigid for stretch].
    #[arg(long, value_parser = parse_start)]
    pub start: Option<StartMapping>,
    /// Machine-readable output.
    #[arg(long)]
    pub json: bool,
    /// The learning thresholds.
    #[command(flatten)]
    pub thresholds: Thresholds,
}

/// `teachonce eval`: every chosen model (both by default) over every directory.
pub fn run(args: &Args) -> CliResult<()> {
    let transfers = if args.transfer.is_empty() {
        vec![TransferArg::TwoFrame, TransferArg::Stretch]
    } else {
        args.transfer.clone()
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
                blend: args.blend.map_or(base.blend, Into::into),
                window: args.window.unwrap_or(base.window),
                start: args.start.unwrap_or(base.start),
            };
            (label, config)
        })
        .collect();
    evaluate(&args.dirs, &args.thresholds.options(), &models, args.json)
}

/// One demonstration of a task, learned.
struct Case {
    /// The demonstration's file name.
    name: String,
    series: String,
    demo: Demo,
    objects: Vec<teachonce_core::SceneObject>,
    program: Box<HostProgram>,
    resources: HostResources,
    /// The recorder's rate (samples over duration), Hz: conditioned programs are
    /// reproduced at it, so that both sides of a comparison are evenly spaced in time.
    recorder_rate: f32,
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
    /// Means per (output, input) series group; `None` unless the task has at least
    /// two series with more than one file each.
    pub series_matrix: Option<SeriesMatrix>,
    /// Every ordered pair compared.
    pub pair_rows: Vec<PairRow>,
}

/// One ordered pair of a task under one model: learned from A, adapted to B's
/// start and objects, compared with B's recording.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PairRow {
    /// Directory name.
    pub task: String,
    /// Model label.
    pub model: String,
    /// The demonstration learned from (file name).
    pub demonstration_a: String,
    /// The demonstration adapted to and compared with (file name).
    pub demonstration_b: String,
    /// MSD, metres; `None` when the adaptation failed.
    pub msd: Option<f64>,
    /// R^2; `None` when the adaptation failed.
    pub r2: Option<f64>,
}

/// Means over the pairs of each (output, input) series group, like the paper's
/// Tables I-IV. Indexed `[output][input]`: output = the demonstration learned from
/// and reproduced (A), input = the demonstration whose frames were used and which
/// the reproduction is compared with (B). Diagonal groups hold pairs A != B of the
/// same series only; self-mappings are checked separately.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SeriesMatrix {
    /// Series tags in natural order (`S2` before `S10`).
    pub series: Vec<String>,
    /// Files per series.
    pub files: Vec<usize>,
    /// Pairs compared per group (failed ones included).
    pub pairs: Vec<Vec<usize>>,
    /// Pairs per group where adaptation failed.
    pub failed: Vec<Vec<usize>>,
    /// Mean MSD per group over the pairs that did not fail, metres.
    pub mean_msd: Vec<Vec<Option<f64>>>,
    /// Mean R^2 per group over the pairs that did not fail.
    pub mean_r2: Vec<Vec<Option<f64>>>,
}

/// Largest number of series printed as a matrix (RAIL's 10 users fit).
pub const MAX_PRINTED_SERIES: usize = 12;

/// The series tag of a demonstration file: its stem up to the first `_`.
pub fn series_tag(path: &Path) -> String {
    let stem = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    match stem.split_once('_') {
        Some((tag, _)) => tag.to_string(),
        None => stem,
    }
}

/// Sort key putting `S2` before `S10` and `u01` before `u10`.
fn natural_key(tag: &str) -> (String, u64, String) {
    let digits_at = tag.find(|c: char| c.is_ascii_digit()).unwrap_or(tag.len());
    let (prefix, rest) = tag.split_at(digits_at);
    let end = rest
        .find(|c: char| !c.is_ascii_digit())
        .unwrap_or(rest.len());
    let number = rest[..end].parse().unwrap_or(0);
    (prefix.to_string(), number, rest[end..].to_string())
}

/// Groups the ordered pairs `(a, b, result)` (a = output, learned from; b = input,
/// adapted to and compared with; indices into `tags`) by series. `None` unless
/// there are at least two series and every series has more than one file.
pub fn series_matrix(
    tags: &[String],
    pairs: &[(usize, usize, Option<Similarity>)],
) -> Option<SeriesMatrix> {
    let mut series: Vec<String> = tags.to_vec();
    series.sort_by_key(|t| natural_key(t));
    series.dedup();
    let files: Vec<usize> = series
        .iter()
        .map(|s| tags.iter().filter(|t| *t == s).count())
        .collect();
    if series.len() < 2 || files.iter().any(|&n| n < 2) {
        return None;
    }
    let group: Vec<usize> = tags
        .iter()
        .map(|t| series.iter().position(|s| s == t).unwrap_or(0))
        .collect();
    let g = series.len();
    let mut count = vec![vec![0usize; g]; g];
    let mut failed = vec![vec![0usize; g]; g];
    let mut msd = vec![vec![0.0f64; g]; g];
    let mut r2 = vec![vec![0.0f64; g]; g];
    for &(a, b, result) in pairs {
        let (Some(&ra), Some(&cb)) = (group.get(a), group.get(b)) else {
            continue;
        };
        if a == b {
            continue;
        }
        count[ra][cb] += 1;
        match result {
            Some(s) => {
                msd[ra][cb] += s.msd;
                r2[ra][cb] += s.r2;
            }
            None => failed[ra][cb] += 1,
        }
    }
    let mean = |sum: &[Vec<f64>]| -> Vec<Vec<Option<f64>>> {
        (0..g)
            .map(|i| {
                (0..g)
                    .map(|k| {
                        let ok = count[i][k] - failed[i][k];
                        (ok > 0).then(|| sum[i][k] / ok as f64)
                    })
                    .collect()
            })
            .collect()
    };
    Some(SeriesMatrix {
        mean_msd: mean(&msd),
        mean_r2: mean(&r2),
        series,
        files,
        pairs: count,
        failed,
    })
}

impl SeriesMatrix {
    /// The two tables (MSD, R^2) as text lines, with the axes explained.
    pub fn lines(&self, task: &str, model: &str) -> Vec<String> {
        let mut out = Vec::new();
        let width = self
            .series
            .iter()
            .map(String::len)
            .max()
            .unwrap_or(0)
            .max(13);
        for (what, cells, digits) in [
            ("mean MSD (m)", &self.mean_msd, 5usize),
            ("mean R2", &self.mean_r2, 3usize),
        ] {
            out.push(format!("series table, task {task}, model {model}: {what}"));
            let mut header = format!("  {:<width$}", "output\\input");
            for s in &self.series {
                header.push_str(&format!(" {s:>9}"));
            }
            out.push(header);
            for (i, s) in self.series.iter().enumerate() {
                let mut row = format!("  {s:<width$}");
                for cell in &cells[i] {
                    match cell {
                        Some(v) => row.push_str(&format!(" {v:>9.digits$}")),
                        None => row.push_str(&format!(" {:>9}", "-")),
                    }
                }
                out.push(row);
            }
        }
        let failed: usize = self.failed.iter().flatten().sum();
        out.push(format!(
            "  rows: output = the demonstration learned from and reproduced; columns: input = the demonstration whose start and objects it was adapted to and which it is compared with (the paper's Tables I-IV); diagonal: pairs of different demonstrations of one series{}",
            if failed > 0 {
                format!("; {failed} failed pairs left out of the means")
            } else {
                String::new()
            }
        ));
        out
    }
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
        let duration = learned.program.duration();
        let steps = learned.condition.samples_in.saturating_sub(1) as f32;
        cases.push(Case {
            name: demo_path
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            series: series_tag(&demo_path),
            demo,
            objects,
            program: learned.program,
            resources: learned.resources,
            recorder_rate: if duration > 0.0 {
                steps / duration
            } else {
                1.0
            },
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
fn compare(
    a: &Case,
    b: &Case,
    config: &AdaptConfig,
    against_recording: bool,
) -> Option<Similarity> {
    // A self-mapping starts at the program's start frame (its first sample on the
    // compact encoding's grid); a pair at the other recording's first sample.
    let start = if against_recording {
        demo_samples(&b.demo).first()?.pose
    } else {
        b.program.frames().first()?.pose
    };
    let (_, objects) = chosen_objects(&a.resources, &b.objects, false).ok()?;
    let adapted = adapt(&a.program, &start, &objects, config).ok()?;
    let conditioned = a.program.samples().len() != a.demo.rows.len();
    let mut reproduced = Vec::with_capacity(adapted.len());
    if conditioned && against_recording {
        // Merged repeats leave the stored samples unevenly spaced in time; the
        // metric pairs samples by index.
        // The path at the demonstrated timing: the metric compares positions.
        let out = setpoints(&adapted, Some(f64::from(a.recorder_rate)), None).ok()?;
        reproduced.extend(out.iter().map(|s| s.pose.position.map(f64::from)));
    } else {
        for j in 0..adapted.len() {
            reproduced.push(adapted.sample(j).ok()?.pose.position.map(f64::from));
        }
    }
    // Compare in the f32 values both sides went through, so self-mappings are exact.
    let reference: Vec<[f64; 3]> = if against_recording {
        demo_samples(&b.demo)
            .iter()
            .map(|s| s.pose.position.map(f64::from))
            .collect()
    } else {
        b.program
            .samples()
            .iter()
            .map(|s| s.sample.pose.position.map(f64::from))
            .collect()
    };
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
    let tags: Vec<String> = cases.iter().map(|c| c.series.clone()).collect();
    let mut results = Vec::new();
    for (label, config) in models {
        progress.set_message(format!("{task} {label}"));
        let self_exact = cases
            .iter()
            .all(|c| compare(c, c, config, false) == Some(Similarity { msd: 0.0, r2: 1.0 }));
        // Rows of the pair matrix, split over the cores.
        let threads = std::thread::available_parallelism()
            .map_or(1, std::num::NonZeroUsize::get)
            .min(n);
        let rows: Vec<Vec<(usize, Option<Similarity>)>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..threads)
                .map(|t| {
                    let cases = &cases;
                    scope.spawn(move || {
                        (t..n)
                            .step_by(threads)
                            .map(|i| {
                                let row: Vec<_> = (0..n)
                                    .filter(|&k| k != i)
                                    .map(|k| (k, compare(&cases[i], &cases[k], config, true)))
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
        let all: Vec<(usize, usize, Option<Similarity>)> = rows
            .into_iter()
            .enumerate()
            .flat_map(|(i, row)| row.into_iter().map(move |(k, s)| (i, k, s)))
            .collect();
        let ok: Vec<Similarity> = all.iter().filter_map(|p| p.2).collect();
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
            series_matrix: series_matrix(&tags, &all),
            pair_rows: all
                .iter()
                .map(|&(i, k, s)| PairRow {
                    task: task.clone(),
                    model: label.clone(),
                    demonstration_a: cases[i].name.clone(),
                    demonstration_b: cases[k].name.clone(),
                    msd: s.map(|s| s.msd),
                    r2: s.map(|s| s.r2),
                })
                .collect(),
        });
    }
    Ok(results)
}

/// Evaluates `models` over the task directories `dirs` and prints (or, with
/// `json`, writes as JSON) one line per task and model.
pub fn evaluate(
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
                e.filter_map(Result::ok)
                    .filter(|e| e.path().to_string_lossy().ends_with(".scene.json"))
                    .count()
            })
            .unwrap_or(0) as u64;
        progress.inc_length(files * files.saturating_sub(1) * models.len() as u64);
        results.extend(eval_task(dir, learn, models, &progress)?);
    }
    progress.finish_and_clear();
    if json {
        return super::print_json(&results);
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
    for r in &results {
        if let Some(m) = r.series_matrix.as_ref() {
            if m.series.len() <= MAX_PRINTED_SERIES {
                println!();
                for line in m.lines(&r.task, &r.model) {
                    println!("{line}");
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim(msd: f64, r2: f64) -> Option<Similarity> {
        Some(Similarity { msd, r2 })
    }

    #[test]
    fn series_tag_is_the_stem_before_the_first_underscore() {
        assert_eq!(series_tag(Path::new("x/T1/S1_d01.csv")), "S1");
        assert_eq!(series_tag(Path::new("u01_d01.csv")), "u01");
        assert_eq!(series_tag(Path::new("a_b_c.csv")), "a");
        assert_eq!(series_tag(Path::new("demo.csv")), "demo");
    }

    #[test]
    fn groups_two_series_of_two_files() {
        // Files 0, 1 are S1; 2, 3 are S2 (given out of order to check sorting).
        let tags: Vec<String> = ["S2", "S1", "S2", "S1"].map(String::from).to_vec();
        // (a = output learned from, b = input compared with).
        let pairs = vec![
            (1, 3, sim(0.1, 0.9)), // S1 -> S1
            (3, 1, sim(0.3, 0.7)), // S1 -> S1
            (0, 2, sim(0.2, 1.0)), // S2 -> S2
            (2, 0, None),          // S2 -> S2, failed
            (1, 0, sim(1.0, 0.5)), // output S1, input S2
            (1, 2, sim(2.0, 0.3)),
            (3, 0, sim(3.0, 0.2)),
            (3, 2, sim(6.0, 0.2)),
            (0, 1, sim(5.0, 0.0)), // output S2, input S1
            (0, 3, sim(7.0, 0.0)),
            (2, 1, sim(5.0, -0.4)),
            (2, 3, sim(7.0, 0.4)),
            (1, 1, sim(0.0, 1.0)), // a self-mapping: never in a group
        ];
        let m = series_matrix(&tags, &pairs).unwrap();
        assert_eq!(m.series, ["S1", "S2"]);
        assert_eq!(m.files, [2, 2]);
        assert_eq!(m.pairs, [[2, 4], [4, 2]].map(|r| r.to_vec()).to_vec());
        assert_eq!(m.failed, [[0, 0], [0, 1]].map(|r| r.to_vec()).to_vec());
        let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-12;
        assert!(close(m.mean_msd[0][0], 0.2));
        assert!(close(m.mean_msd[0][1], 3.0));
        assert!(close(m.mean_msd[1][0], 6.0));
        assert!(close(m.mean_msd[1][1], 0.2));
        assert!(close(m.mean_r2[0][0], 0.8));
        assert!(close(m.mean_r2[0][1], 0.3));
        assert!(close(m.mean_r2[1][0], 0.0));
        assert!(close(m.mean_r2[1][1], 1.0));
        let text = m.lines("T1", "stretch").join("\n");
        assert!(text.contains("output\\input"), "{text}");
        assert!(text.contains("1 failed pairs"), "{text}");
        assert!(text.contains("   3.00000"), "{text}");
        // Lines never start with the task name (the per-task rows do).
        assert!(m.lines("T1", "x").iter().all(|l| !l.starts_with("T1")));
    }

    #[test]
    fn no_matrix_for_one_series_or_single_files() {
        let one: Vec<String> = ["S1", "S1"].map(String::from).to_vec();
        assert_eq!(series_matrix(&one, &[(0, 1, sim(1.0, 1.0))]), None);
        let singles: Vec<String> = ["a", "b", "c"].map(String::from).to_vec();
        assert_eq!(series_matrix(&singles, &[(0, 1, sim(1.0, 1.0))]), None);
        let uneven: Vec<String> = ["S1", "S1", "S2"].map(String::from).to_vec();
        assert_eq!(series_matrix(&uneven, &[]), None);
    }

    #[test]
    fn natural_order() {
        let mut tags = vec!["S10", "S2", "u10", "u01", "S1", "T3"];
        tags.sort_by_key(|t| natural_key(t));
        assert_eq!(tags, ["S1", "S2", "S10", "T3", "u01", "u10"]);
    }
}
