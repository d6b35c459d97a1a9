//! The issue 17 measurement: every ordered pair of each task directory given (RAIL
//! REACHING and PUSHING: 3,540 each) and the quickstart's scenes, adapted with
//! `adapt --robot panda --rate 1000` (jerk-limited, joint-space fitted), against the
//! same pair with the Panda's speed and acceleration as caps and no jerk limit (the
//! stream before jerk limiting). Prints, per task, the worst 1 ms finite difference
//! of each Cartesian quantity against the Panda's limit (as the FCI computes them
//! from consecutive commands) and the duration ratios, on the stream `adapt --robot
//! panda --no-check` writes (the cost of the jerk limit), then how the joint-space
//! fit of `adapt --robot panda` ends (passed, out of the arm's reach, refused) and
//! its duration ratio.
//!
//! ```text
//! cargo run --release -p teachonce --example panda_streams -- ../shared/data/rail/REACHING ../shared/data/rail/PUSHING
//! ```
//! (`--every K` takes every K-th pair only; `--threads N`, default 2; `--no-fit` measures
//! the Cartesian streams only, without the joint-space fit, about 10 times faster.)

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use teachonce::cmd::adapt::reproduce;
use teachonce::pipeline::{learn_files, read_new_scene, AdaptOptions, LearnOptions, Scaling};
use teachonce::robot::check::{cartesian_limits, cartesian_peaks};
use teachonce::robot::{self, RobotProfile, DEFAULT_LIMIT_SCALE};
use teachonce_core::{Setpoint, TimeLimits};

fn duration(stream: &[Setpoint]) -> f64 {
    match (stream.first(), stream.last()) {
        (Some(a), Some(b)) => f64::from(b.t - a.t),
        _ => 0.0,
    }
}

/// The joint-space fit of one pair.
enum Fit {
    Passed {
        duration_ratio: f64,
        dilated: bool,
    },
    OutOfReach,
    /// The path passes a singularity of a Panda at the data's origin.
    Singular,
    /// A joint leaves its range.
    JointRange,
    Refused(String),
    /// Not fitted (`--no-fit`).
    NotRun,
}

/// One pair's result.
struct Pair {
    name: String,
    /// The `--no-check` stream's worst finite differences over the Panda's limits.
    ratios: [f64; 6],
    /// Its duration over the caps-only stream's.
    duration_ratio: f64,
    fitted: Fit,
}

fn measure(demo: &Path, scene: &Path, new_scene: &Path, panda: &RobotProfile, fit: bool) -> Pair {
    let name = format!(
        "{} -> {}",
        demo.file_stem().unwrap_or_default().to_string_lossy(),
        new_scene.file_name().unwrap_or_default().to_string_lossy()
    );
    let learned = match learn_files(demo, scene, &LearnOptions::default()) {
        Ok(l) => l,
        Err(e) => panic!("learn {}: {e}", demo.display()),
    };
    let program = &learned.program;
    let scene = read_new_scene(new_scene, program, &learned.resources, false)
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    let published = panda.cartesian;
    let planned = panda.planning_limits(DEFAULT_LIMIT_SCALE);
    let caps_only = Scaling {
        caps: TimeLimits {
            max_jerk: f32::INFINITY,
            max_angular_jerk: f32::INFINITY,
            ..planned
        },
        ..Scaling::default()
    };
    let options = |scaling: Scaling| AdaptOptions {
        rate: Some(1000.0),
        scaling: Some(scaling),
        ..AdaptOptions::default()
    };
    let reference = reproduce(program, &scene, &options(caps_only))
        .unwrap_or_else(|e| panic!("{name} (caps only): {e}"));
    let with_robot = Scaling {
        caps: planned,
        robot: Some(*panda),
        ..Scaling::default()
    };
    let mut robot_options = options(with_robot);
    // The Cartesian stream (`--no-check`): the jerk limiting's cost.
    robot_options.joint_check.skip = true;
    let smooth = reproduce(program, &scene, &robot_options)
        .unwrap_or_else(|e| panic!("{name} (--no-check): {e}"));
    let fd = cartesian_peaks(&smooth.rows, 1e-3);
    let mut ratios = [0.0; 6];
    for (r, (v, l)) in ratios
        .iter_mut()
        .zip(fd.iter().zip(cartesian_limits(&published)))
    {
        *r = v / l;
    }
    // Fitted into the joints (RAIL's frame is not a Panda's base frame: some
    // scenes are out of its reach).
    robot_options.joint_check.skip = false;
    let fitted = fit.then(|| reproduce(program, &scene, &robot_options));
    let reach = "out of the panda arm's reach";
    Pair {
        name,
        ratios,
        duration_ratio: duration(&smooth.rows) / duration(&reference.rows),
        fitted: match &fitted {
            None => Fit::NotRun,
            Some(Ok(r)) => Fit::Passed {
                duration_ratio: duration(&r.rows) / duration(&reference.rows),
                dilated: r.joints.as_ref().is_some_and(|(f, _)| f.dilation < 1.0),
            },
            Some(Err(e)) if e.to_string().contains("passes a singularity") => Fit::Singular,
            Some(Err(e)) if e.to_string().contains(reach) => Fit::OutOfReach,
            Some(Err(e)) if e.to_string().contains("outside its range") => Fit::JointRange,
            Some(Err(e)) => Fit::Refused(e.to_string()),
        },
    }
}

fn task_pairs(dir: &Path) -> Vec<(PathBuf, PathBuf, PathBuf)> {
    let mut csvs: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    csvs.sort();
    let mut out = Vec::new();
    for a in &csvs {
        for b in &csvs {
            if a != b {
                out.push((
                    a.clone(),
                    a.with_extension("scene.json"),
                    b.with_extension("scene.json"),
                ));
            }
        }
    }
    out
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mut dirs = Vec::new();
    let (mut every, mut threads, mut fit) = (1usize, 2usize, true);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--every" => every = args.next().and_then(|v| v.parse().ok()).unwrap_or(1),
            "--threads" => threads = args.next().and_then(|v| v.parse().ok()).unwrap_or(2),
            "--no-fit" => fit = false,
            _ => dirs.push(PathBuf::from(a)),
        }
    }
    let panda = robot::profile("panda").expect("the panda profile");
    println!(
        "| task | pairs | v | a | j | w | alpha | angular j | streams over a limit | duration / caps only: mean / max | joint fit: passed / out of reach / through a singularity / a joint out of range / refused (a joint rate) | fitted duration / caps only: max |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for dir in dirs {
        let pairs: Vec<_> = task_pairs(&dir).into_iter().step_by(every.max(1)).collect();
        let next = AtomicUsize::new(0);
        let done = AtomicUsize::new(0);
        let results: Vec<Pair> = std::thread::scope(|s| {
            let workers: Vec<_> = (0..threads.max(1))
                .map(|_| {
                    s.spawn(|| {
                        let mut mine = Vec::new();
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            let Some((demo, scene, new_scene)) = pairs.get(i) else {
                                break;
                            };
                            mine.push(measure(demo, scene, new_scene, &panda, fit));
                            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                            if d.is_multiple_of(100) {
                                eprintln!("{}: {d} of {}", dir.display(), pairs.len());
                            }
                        }
                        mine
                    })
                })
                .collect();
            workers
                .into_iter()
                .flat_map(|w| w.join().expect("worker"))
                .collect()
        });
        let mut worst = [0.0f64; 6];
        for p in &results {
            for (w, r) in worst.iter_mut().zip(p.ratios) {
                *w = w.max(r);
            }
        }
        let over: Vec<&Pair> = results
            .iter()
            .filter(|p| p.ratios.iter().any(|&r| r > 1.0))
            .collect();
        let n = results.len().max(1) as f64;
        let mean = results.iter().map(|p| p.duration_ratio).sum::<f64>() / n;
        let slowest = results
            .iter()
            .max_by(|a, b| a.duration_ratio.total_cmp(&b.duration_ratio));
        let passed: Vec<(f64, bool, &str)> = results
            .iter()
            .filter_map(|p| match p.fitted {
                Fit::Passed {
                    duration_ratio,
                    dilated,
                } => Some((duration_ratio, dilated, p.name.as_str())),
                _ => None,
            })
            .collect();
        let fit_slowest = passed.iter().max_by(|a, b| a.0.total_cmp(&b.0));
        let out_of_reach = results
            .iter()
            .filter(|p| matches!(p.fitted, Fit::OutOfReach))
            .count();
        let singular = results
            .iter()
            .filter(|p| matches!(p.fitted, Fit::Singular))
            .count();
        let joint_range = results
            .iter()
            .filter(|p| matches!(p.fitted, Fit::JointRange))
            .count();
        let refused: Vec<(&str, &str)> = results
            .iter()
            .filter_map(|p| match &p.fitted {
                Fit::Refused(e) => Some((p.name.as_str(), e.as_str())),
                _ => None,
            })
            .collect();
        let task = dir.file_name().unwrap_or_default().to_string_lossy();
        println!(
            "| {task} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {mean:.4} / {:.4} ({}) | {} | {} |",
            results.len(),
            worst[0],
            worst[1],
            worst[2],
            worst[3],
            worst[4],
            worst[5],
            over.len(),
            slowest.map_or(0.0, |p| p.duration_ratio),
            slowest.map_or("", |p| p.name.as_str()),
            if fit {
                format!(
                    "{} / {out_of_reach} / {singular} / {joint_range} / {}",
                    passed.len(),
                    refused.len()
                )
            } else {
                "not run (`--no-fit`)".into()
            },
            fit_slowest.map_or("-".into(), |p| format!("{:.4} ({})", p.0, p.2)),
        );
        eprintln!(
            "{task}: joint fit dilated the motion on {} of {} passed pairs",
            passed.iter().filter(|p| p.1).count(),
            passed.len()
        );
        for p in over.iter().take(5) {
            eprintln!("over a limit: {}: {:?}", p.name, p.ratios);
        }
        for (name, e) in refused.iter().take(5) {
            eprintln!("refused: {name}: {e}");
        }
    }
}
