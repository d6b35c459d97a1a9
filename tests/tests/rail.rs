//! The real RAIL demonstrations (REACHING, PUSHING): learn from every file,
//! adapt to the next file's scene and to its own, and the pairwise cross
//! validation of `teachonce eval` against the measured accuracy.
//!
//! The data set lives beside the project (`../shared/data/rail` from the
//! workspace root) for developers and CI, not in a user's clone; set
//! `TEACHONCE_RAIL_DIR` to point elsewhere. Without it the tests say SKIPPED.

use std::ffi::{OsStr, OsString};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use teachonce::pipeline::{
    adapt_to, learn_files, read_new_scene, setpoints, LearnOptions, Scaling,
};
use teachonce_core::AdaptConfig;
use teachonce_tests::binary::{teachonce_bin, teachonce_release_bin};

const TASKS: [&str; 2] = ["REACHING", "PUSHING"];

/// The data set root, or `None` (with a visible message) when it is absent.
fn rail_dir(test: &str) -> Option<PathBuf> {
    let dir = match std::env::var_os("TEACHONCE_RAIL_DIR") {
        Some(d) => PathBuf::from(d),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/rail"),
    };
    if dir.is_dir() {
        for task in TASKS {
            assert!(
                dir.join(task).is_dir(),
                "{}: the RAIL data set is incomplete: no {task}/",
                dir.display()
            );
        }
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: {test}: RAIL data set {} not found (set TEACHONCE_RAIL_DIR)",
            dir.display()
        );
        None
    }
}

/// `(NAME.csv, NAME.scene.json)` pairs of a task directory, sorted.
fn pairs(task_dir: &Path) -> Vec<(PathBuf, PathBuf)> {
    let mut csvs: Vec<PathBuf> = fs::read_dir(task_dir)
        .unwrap_or_else(|e| panic!("{}: {e}", task_dir.display()))
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    csvs.sort();
    csvs.into_iter()
        .map(|csv| {
            let scene = csv.with_extension("scene.json");
            assert!(scene.is_file(), "{} has no scene", csv.display());
            (csv, scene)
        })
        .collect()
}

/// Runs the binary, expecting success; returns stdout.
fn teachonce(args: &[&OsStr]) -> String {
    run_expecting_success(teachonce_bin(), args)
}

fn run_expecting_success(bin: &Path, args: &[&OsStr]) -> String {
    let out = Command::new(bin)
        .args(args)
        .output()
        .expect("cannot start teachonce");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && !stderr.contains("panicked"),
        "teachonce {args:?}: {:?}\n{stderr}",
        out.status
    );
    String::from_utf8(out.stdout).expect("stdout is UTF-8")
}

// ---------------------------------------------------------------------------

/// Data rows of a CSV (after the header), fields parsed as f64.
fn csv_rows(path: &Path) -> (String, Vec<Vec<f64>>) {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines.next().expect("header").to_string();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|f| {
                    f.parse::<f64>()
                        .unwrap_or_else(|e| panic!("{}: `{f}`: {e}", path.display()))
                })
                .collect()
        })
        .collect();
    (header, rows)
}

#[test]
fn every_rail_demonstration_learns_and_adapts_to_the_next_scene_and_its_own() {
    let Some(root) = rail_dir("every_rail_demonstration_learns_and_adapts") else {
        return;
    };
    let config = AdaptConfig::default();
    let mut adaptations = 0;
    let mut unchanged = 0;
    for task in TASKS {
        let files = pairs(&root.join(task));
        assert_eq!(files.len(), 60, "{task}: demonstrations");
        for (i, (csv, scene)) in files.iter().enumerate() {
            let learned = learn_files(csv, scene, &LearnOptions::default())
                .unwrap_or_else(|e| panic!("learn {}: {e}", csv.display()));
            let program = &learned.program;
            let n = program.samples().len();
            assert!(n >= 2, "{}", csv.display());
            assert!(!program.segments().is_empty(), "{}", csv.display());
            assert_eq!(
                program.frames().len(),
                2,
                "{}: start + target",
                csv.display()
            );
            let next = &files[(i + 1) % files.len()].1;
            for new_scene in [next, scene] {
                let what = format!("{} -> {}", csv.display(), new_scene.display());
                let s = read_new_scene(new_scene, program, &learned.resources, false)
                    .unwrap_or_else(|e| panic!("{what}: {e}"));
                let adapted =
                    adapt_to(program, &s, &config).unwrap_or_else(|e| panic!("{what}: {e}"));
                let points =
                    setpoints(&adapted, None, None).unwrap_or_else(|e| panic!("{what}: {e}"));
                assert_eq!(points.len(), n, "{what}");
                for (j, (p, demo)) in points.iter().zip(program.samples()).enumerate() {
                    assert_eq!(p.t.to_bits(), demo.sample.t.to_bits(), "{what}: sample {j}");
                    let mut values = p.pose.position.iter().chain(&p.pose.orientation);
                    assert!(values.all(|v| v.is_finite()), "{what}: sample {j}: {p:?}");
                    let norm = p
                        .pose
                        .orientation
                        .iter()
                        .map(|&q| f64::from(q).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    assert!((norm - 1.0).abs() <= 1e-5, "{what}: sample {j}: {norm}");
                    // Reaching and pushing stay within a metre or two of the base.
                    assert!(
                        p.pose.position.iter().all(|v| v.abs() < 2.0),
                        "{what}: sample {j}: {p:?}"
                    );
                }
                if new_scene == scene {
                    // The scene's `start` is the first tool pose, unrounded (the CSV
                    // has 6 digits): the reproduction stays within a millimetre.
                    for (j, (p, demo)) in points.iter().zip(program.samples()).enumerate() {
                        let d = p
                            .pose
                            .position
                            .iter()
                            .zip(&demo.sample.pose.position)
                            .map(|(a, b)| f64::from(a - b).powi(2))
                            .sum::<f64>()
                            .sqrt();
                        assert!(d < 1e-3, "{what}: sample {j} is {d} m off");
                    }
                }
                // Segments come in time order.
                assert!(
                    points.windows(2).all(|w| w[0].segment <= w[1].segment),
                    "{what}"
                );
                adaptations += 1;
            }
            // Started exactly at the first sample, the own scene gives back the
            // demonstration bit for bit, time scaling on (nothing to slow).
            let mut own =
                read_new_scene(scene, program, &learned.resources, false).expect("read again");
            own.start = program.samples()[0].sample.pose;
            let adapted = adapt_to(program, &own, &config).expect("adapt to own scene");
            let points = setpoints(&adapted, None, Some(&Scaling::default())).expect("setpoints");
            for (j, (p, demo)) in points.iter().zip(program.samples()).enumerate() {
                assert!(
                    p.pose.bits_eq(&demo.sample.pose)
                        && p.t.to_bits() == demo.sample.t.to_bits()
                        && p.gripper.to_bits() == demo.sample.gripper.to_bits(),
                    "{}: sample {j}: {:?} instead of {:?}",
                    csv.display(),
                    p,
                    demo.sample
                );
            }
            unchanged += 1;
        }
    }
    assert_eq!(adaptations, 240);
    assert_eq!(unchanged, 120);
}

#[test]
fn rail_learn_and_adapt_through_the_binary() {
    let Some(root) = rail_dir("rail_learn_and_adapt_through_the_binary") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("temp dir");
    let reaching = pairs(&root.join("REACHING"));
    let pushing = pairs(&root.join("PUSHING"));
    let last = pushing.len() - 1;
    let cases = [
        (&reaching[0], &reaching[1].1),
        (&pushing[0], &pushing[0].1),
        (&pushing[last], &pushing[0].1),
    ];
    for (k, ((csv, scene), new_scene)) in cases.into_iter().enumerate() {
        let program = tmp.path().join(format!("p{k}.teach"));
        let out = tmp.path().join(format!("out{k}.csv"));
        let stdout = teachonce(&[
            "learn".as_ref(),
            csv.as_os_str(),
            "--scene".as_ref(),
            scene.as_os_str(),
            "-o".as_ref(),
            program.as_os_str(),
        ]);
        assert!(
            stdout.contains("2 frames") && stdout.contains("conditioned:"),
            "{stdout}"
        );
        let stdout = teachonce(&[
            "adapt".as_ref(),
            program.as_os_str(),
            "--scene".as_ref(),
            new_scene.as_os_str(),
            "-o".as_ref(),
            out.as_os_str(),
        ]);
        assert!(stdout.contains("peak speed"), "{stdout}");
        let (demo_header, demo) = csv_rows(csv);
        assert_eq!(demo_header, "t,x,y,z,qw,qx,qy,qz");
        let (header, rows) = csv_rows(&out);
        assert_eq!(header, "t,x,y,z,qw,qx,qy,qz,segment");
        // Conditioning merged the repeated samples: fewer rows, same first time; time
        // scaling (on by default) may only make the motion longer.
        assert!(rows.len() < demo.len(), "{}", out.display());
        assert!(stdout.contains("duration"), "{stdout}");
        let time = |row: &[f64]| row[0] as f32;
        assert_eq!(time(&rows[0]), time(&demo[0]), "{}", out.display());
        assert!(time(&rows[rows.len() - 1]) >= time(&demo[demo.len() - 1]));
        for (j, r) in rows.iter().enumerate() {
            assert!(
                r.iter().all(|v| v.is_finite()),
                "{}: row {j}",
                out.display()
            );
            assert!(
                j == 0 || time(r) > time(&rows[j - 1]),
                "{}: row {j}: t",
                out.display()
            );
            let norm = r[4..8].iter().map(|q| q * q).sum::<f64>().sqrt();
            assert!((norm - 1.0).abs() <= 1e-5, "{}: row {j}", out.display());
        }
    }
}

#[test]
fn rail_cross_validation_matches_the_measured_accuracy() {
    let Some(root) = rail_dir("rail_cross_validation_matches_the_measured_accuracy") else {
        return;
    };
    let dirs: Vec<OsString> = TASKS
        .iter()
        .map(|t| root.join(t).into_os_string())
        .collect();
    let mut args: Vec<&OsStr> = vec!["eval".as_ref(), "--json".as_ref()];
    args.extend(dirs.iter().map(OsString::as_os_str));
    let stdout = run_expecting_success(teachonce_release_bin(), &args);
    let results: serde_json::Value = serde_json::from_str(&stdout).expect("eval --json is JSON");
    let results = results.as_array().expect("array of results");
    assert_eq!(results.len(), 4, "{stdout}");
    // Upper bounds of the mean MSD (metres) and lower bounds of the mean R^2, a few
    // per cent from what this method measures: a regression fails. The measured
    // values are printed.
    let bounds = |task: &str, model: &str| match (task, model) {
        // The default at or below the thin-plate spline's 0.0568 on REACHING and within
        // 10 % of the human floor (0.0578) on PUSHING (BENCHMARKS.md): measured 0.0565 /
        // 0.0627, R^2 0.967 / 0.947.
        ("REACHING", "two-frame") => (0.0568, 0.965),
        ("PUSHING", "two-frame") => (0.0635, 0.945),
        ("REACHING", "stretch") => (0.070, 0.93),
        ("PUSHING", "stretch") => (0.100, 0.83),
        other => panic!("unexpected result {other:?}"),
    };
    for task in TASKS {
        for model in ["two-frame", "stretch"] {
            let r = results
                .iter()
                .find(|r| r["task"] == task && r["model"] == model)
                .unwrap_or_else(|| panic!("no result for {task} {model}: {stdout}"));
            assert_eq!(r["pairs"], 3540, "{r}");
            assert_eq!(r["failed"], 0, "{r}");
            assert_eq!(r["self_mappings_exact"], true, "{r}");
            let (max_msd, min_r2) = bounds(task, model);
            let msd = r["mean_msd"].as_f64().expect("mean_msd");
            let r2 = r["mean_r2"].as_f64().expect("mean_r2");
            println!(
                "{task} {model}: mean MSD {msd:.4} m (bound {max_msd}), mean R2 {r2:.4} (bound {min_r2})"
            );
            assert!(
                msd.is_finite() && msd > 0.0 && msd <= max_msd,
                "{task} {model}: mean MSD {msd} m is above {max_msd} m"
            );
            assert!(
                r2 >= min_r2 && r2 <= 1.0,
                "{task} {model}: mean R2 {r2} is below {min_r2}"
            );
        }
    }
}
