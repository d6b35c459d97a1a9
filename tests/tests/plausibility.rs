//! The plausibility checks of `teachonce learn` through the binary: good files
//! (the quickstart's, every RAIL demonstration) learn without a warning; each
//! kind of probably-wrong input warns with a one-line message naming the file and
//! the fix, and is refused under `--strict` with nothing written.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use teachonce_tests::binary::teachonce_bin;

struct Run {
    ok: bool,
    stdout: String,
    stderr: String,
}

fn teachonce(args: &[&Path]) -> Run {
    let out = Command::new(teachonce_bin())
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("cannot start teachonce");
    Run {
        ok: out.status.success(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn p(s: &str) -> &Path {
    Path::new(s)
}

/// The quickstart's demonstration and scene in a temporary directory.
struct Quickstart {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
}

impl Quickstart {
    fn new() -> Self {
        let tmp = tempfile::tempdir().expect("temp dir");
        let dir = tmp.path().join("demo");
        let run = teachonce(&[p("demo"), p("--out"), &dir]);
        assert!(run.ok, "teachonce demo: {}", run.stderr);
        Quickstart { _tmp: tmp, dir }
    }
    fn demo(&self) -> PathBuf {
        self.dir.join("demo.csv")
    }
    fn scene(&self) -> PathBuf {
        self.dir.join("scene.json")
    }
    fn file(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

/// Rewrites the data rows of a CSV (header kept), field by field.
fn rewrite_csv(from: &Path, to: &Path, edit: impl Fn(&[String], &mut Vec<f64>)) {
    let text = fs::read_to_string(from).expect("read csv");
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_string)
        .collect();
    let mut out = header.join(",") + "\n";
    for line in lines {
        let mut row: Vec<f64> = line
            .split(',')
            .map(|v| v.parse().expect("number"))
            .collect();
        edit(&header, &mut row);
        let fields: Vec<String> = row.iter().map(f64::to_string).collect();
        out += &(fields.join(",") + "\n");
    }
    fs::write(to, out).expect("write csv");
}

fn column(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"))
}

/// Rewrites a scene JSON through serde_json.
fn rewrite_scene(from: &Path, to: &Path, edit: impl Fn(&mut serde_json::Value)) {
    let mut v: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(from).expect("read scene")).expect("json");
    edit(&mut v);
    fs::write(to, serde_json::to_string_pretty(&v).expect("json")).expect("write scene");
}

fn scale_positions(v: &mut serde_json::Value, factor: f64) {
    let scale = |pos: &mut serde_json::Value| {
        for c in pos.as_array_mut().expect("position array") {
            *c = serde_json::json!(c.as_f64().expect("number") * factor);
        }
    };
    if let Some(start) = v.get_mut("start") {
        scale(&mut start["position"]);
    }
    for o in v["objects"].as_array_mut().expect("objects") {
        scale(&mut o["position"]);
        o["radius"] = serde_json::json!(o["radius"].as_f64().expect("radius") * factor);
    }
}

/// `learn` warns (exit 0, program written) with a message containing each of
/// `needles`; under `--strict` it refuses and writes nothing.
fn assert_warns(demo: &Path, scene: &Path, needles: &[&str]) {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("p.teach");
    let run = teachonce(&[p("learn"), demo, p("--scene"), scene, p("-o"), &out]);
    assert!(run.ok, "learn: {}", run.stderr);
    let warnings: Vec<&str> = run
        .stderr
        .lines()
        .filter(|l| l.starts_with("teachonce: warning: "))
        .collect();
    for needle in needles {
        assert!(
            warnings
                .iter()
                .any(|w| w.contains(needle) && w.contains("; fix: ")),
            "no warning with {needle:?}: {}",
            run.stderr
        );
    }
    assert!(out.is_file());
    let strict = dir.path().join("strict.teach");
    let run = teachonce(&[
        p("learn"),
        demo,
        p("--scene"),
        scene,
        p("-o"),
        &strict,
        p("--strict"),
    ]);
    assert!(!run.ok, "--strict accepted: {}", run.stdout);
    assert!(run.stderr.contains("teachonce: error: "), "{}", run.stderr);
    assert!(
        run.stderr.contains("refused under --strict"),
        "{}",
        run.stderr
    );
    assert!(!strict.exists(), "--strict wrote {}", strict.display());
}

#[test]
fn the_quickstart_learns_without_a_warning() {
    let q = Quickstart::new();
    let out = q.file("again.teach");
    let run = teachonce(&[
        p("learn"),
        &q.demo(),
        p("--scene"),
        &q.scene(),
        p("-o"),
        &out,
    ]);
    assert!(run.ok, "{}", run.stderr);
    assert!(!run.stderr.contains("warning"), "{}", run.stderr);
}

#[test]
fn millimetres_are_named() {
    let q = Quickstart::new();
    let (demo, scene) = (q.file("mm.csv"), q.file("mm.json"));
    rewrite_csv(&q.demo(), &demo, |h, row| {
        for c in ["x", "y", "z"] {
            row[column(h, c)] *= 1000.0;
        }
    });
    rewrite_scene(&q.scene(), &scene, |v| scale_positions(v, 1000.0));
    assert_warns(&demo, &scene, &["demo", "millimetres", "mm.json"]);
}

#[test]
fn quaternions_in_xyzw_order_under_a_wxyz_header_are_named() {
    let q = Quickstart::new();
    let demo = q.file("xyzw.csv");
    rewrite_csv(&q.demo(), &demo, |h, row| {
        let (w, x, y, z) = (
            column(h, "qw"),
            column(h, "qx"),
            column(h, "qy"),
            column(h, "qz"),
        );
        let (qw, qx, qy, qz) = (row[w], row[x], row[y], row[z]);
        // The file holds x,y,z,w under the w,x,y,z names.
        row[w] = qx;
        row[x] = qy;
        row[y] = qz;
        row[z] = qw;
    });
    assert_warns(&demo, &q.scene(), &["x,y,z,w"]);
}

#[test]
fn swapped_x_and_y_columns_are_named() {
    let q = Quickstart::new();
    let demo = q.file("swapped.csv");
    rewrite_csv(&q.demo(), &demo, |h, row| {
        row.swap(column(h, "x"), column(h, "y"));
    });
    assert_warns(&demo, &q.scene(), &["x and y columns look swapped"]);
}

#[test]
fn a_start_far_from_the_first_sample_is_named() {
    let q = Quickstart::new();
    let scene = q.file("far.json");
    rewrite_scene(&q.scene(), &scene, |v| {
        let x = v["start"]["position"][0].as_f64().expect("x");
        v["start"]["position"][0] = serde_json::json!(x + 0.6);
    });
    assert_warns(
        &q.demo(),
        &scene,
        &["0.600 m from the demonstration's first sample"],
    );
}

#[test]
fn an_object_the_demonstration_never_approaches_is_named() {
    let q = Quickstart::new();
    let scene = q.file("extra.json");
    rewrite_scene(&q.scene(), &scene, |v| {
        let extra = serde_json::json!({"name": "mug", "kind": "mug",
            "position": [0.2, 0.6, 0.05], "orientation_wxyz": [1, 0, 0, 0], "radius": 0.04});
        v["objects"].as_array_mut().expect("objects").push(extra);
    });
    assert_warns(
        &q.demo(),
        &scene,
        &["object `mug` (kind `mug`) is never approached"],
    );
}

/// `adapt` to a scene written in millimetres: warned (the scene's units, and without
/// time scaling the peak speed far above the demonstration's), refused under
/// `--strict` with nothing written; time-scaled, refused as beyond the jerk filter's
/// range.
#[test]
fn adapting_to_a_scene_in_millimetres_is_named() {
    let q = Quickstart::new();
    let scene = q.file("mm-new.json");
    rewrite_scene(&q.file("scene-moved.json"), &scene, |v| {
        for o in v["objects"].as_array_mut().expect("objects") {
            for c in o["position"].as_array_mut().expect("position") {
                *c = serde_json::json!(c.as_f64().expect("number") * 1000.0);
            }
        }
    });
    let program = q.file("pick-place.teach");
    let out = q.file("mm.csv");
    let run = teachonce(&[
        p("adapt"),
        &program,
        p("--scene"),
        &scene,
        p("-o"),
        &out,
        p("--no-time-scaling"),
    ]);
    assert!(run.ok, "{}", run.stderr);
    assert!(
        run.stderr.contains("mm-new.json: cube: position"),
        "{}",
        run.stderr
    );
    assert!(run.stderr.contains("millimetres"), "{}", run.stderr);
    assert!(
        run.stderr.contains("the adapted peak speed"),
        "{}",
        run.stderr
    );
    let strict = q.file("strict.csv");
    let run = teachonce(&[
        p("adapt"),
        &program,
        p("--scene"),
        &scene,
        p("-o"),
        &strict,
        p("--strict"),
        p("--no-time-scaling"),
    ]);
    assert!(!run.ok);
    assert!(
        run.stderr.contains("refused under --strict"),
        "{}",
        run.stderr
    );
    assert!(!strict.exists());
    // Time-scaled (the default) a path kilometres from the origin is refused
    // outright: beyond the jerk filter's 16 m, naming the scene and the fix.
    let run = teachonce(&[p("adapt"), &program, p("--scene"), &scene, p("-o"), &strict]);
    assert!(!run.ok);
    assert!(
        run.stderr.contains("mm-new.json: sample")
            && run.stderr.contains("more than 16 m from the world origin")
            && run.stderr.contains("fix: give the scene in metres"),
        "{}",
        run.stderr
    );
    assert!(!strict.exists());
    // The quickstart's own new scenes adapt without a warning.
    for name in ["moved", "cube-turned", "swapped-sides", "robot-moved"] {
        let scene = q.file(&format!("scene-{name}.json"));
        let run = teachonce(&[p("adapt"), &program, p("--scene"), &scene, p("-o"), &out]);
        assert!(
            run.ok && !run.stderr.contains("warning"),
            "{name}: {}",
            run.stderr
        );
    }
}

#[test]
fn a_program_or_a_scene_passed_as_the_demonstration_is_named() {
    let q = Quickstart::new();
    let out = q.file("x.teach");
    let program = q.file("pick-place.teach");
    let run = teachonce(&[
        p("learn"),
        &program,
        p("--scene"),
        &q.scene(),
        p("-o"),
        &out,
    ]);
    assert!(!run.ok);
    assert!(
        run.stderr
            .contains("pick-place.teach: this is a teachonce program file"),
        "{}",
        run.stderr
    );
    let run = teachonce(&[
        p("learn"),
        &q.scene(),
        p("--scene"),
        &q.scene(),
        p("-o"),
        &out,
    ]);
    assert!(!run.ok);
    assert!(
        run.stderr.contains("scene.json: this is JSON"),
        "{}",
        run.stderr
    );
    assert!(!out.exists());
}

/// Every real RAIL demonstration learns in its own scene without a warning.
#[test]
fn every_rail_demonstration_learns_without_a_warning() {
    let dir = match std::env::var_os("TEACHONCE_RAIL_DIR") {
        Some(d) => PathBuf::from(d),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/rail"),
    };
    if !dir.is_dir() {
        eprintln!("SKIPPED: RAIL data set {} not found", dir.display());
        return;
    }
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("p.teach");
    let mut learned = 0;
    for task in ["REACHING", "PUSHING"] {
        let mut csvs: Vec<PathBuf> = fs::read_dir(dir.join(task))
            .expect("task dir")
            .map(|e| e.expect("entry").path())
            .filter(|p| p.extension().is_some_and(|x| x == "csv"))
            .collect();
        csvs.sort();
        for csv in csvs {
            let scene = csv.with_extension("scene.json");
            let run = teachonce(&[p("learn"), &csv, p("--scene"), &scene, p("-o"), &out]);
            assert!(run.ok, "{}: {}", csv.display(), run.stderr);
            assert!(
                !run.stderr.contains("warning"),
                "{}: {}",
                csv.display(),
                run.stderr
            );
            learned += 1;
        }
    }
    assert_eq!(learned, 120);
}
