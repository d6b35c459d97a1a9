//! End-to-end tests of the `teachonce` binary: the quickstart, learn + adapt
//! (exact reproduction of an unchanged scene, resampling), inspect, plot, eval,
//! and every kind of bad input (one-line error naming the file, the line and the
//! fix; no output file written or touched; no panic).
//!
//! The binary is `target/<profile>/teachonce` next to this test executable; it
//! is built with `cargo build -p teachonce` (same profile) when missing or older
//! than the host and core sources.

use std::collections::{BTreeMap, BTreeSet};
use std::ffi::{OsStr, OsString};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};

use teachonce::format::demo_csv::format_demo;
use teachonce::format::program_file::MAX_SAMPLES;
use teachonce::format::scene::{format_scene, SceneFile};
use teachonce::generate::pick_place::PickPlace;
use teachonce_tests::binary::teachonce_bin;
use teachonce_tests::python::python_with;

// ---------------------------------------------------------------------------
// Locating and running the binary.

/// What one run of the binary did.
#[derive(Debug)]
struct Run {
    status: ExitStatus,
    stdout: String,
    stderr: String,
}

impl Run {
    fn assert_ok(&self, what: &str) -> &Self {
        assert!(
            self.status.success(),
            "{what}: exit {:?}\nstdout:\n{}\nstderr:\n{}",
            self.status,
            self.stdout,
            self.stderr
        );
        assert!(!self.stderr.contains("panicked"), "{what}: {}", self.stderr);
        self
    }
}

fn teachonce<I, S>(args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let out = Command::new(teachonce_bin())
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("cannot start teachonce");
    Run {
        status: out.status,
        stdout: String::from_utf8(out.stdout).expect("stdout is UTF-8"),
        stderr: String::from_utf8(out.stderr).expect("stderr is UTF-8"),
    }
}

/// Builds an argument list from strings and paths.
macro_rules! args {
    ($($a:expr),* $(,)?) => {
        Vec::<OsString>::from([$(OsString::from($a)),*])
    };
}

// ---------------------------------------------------------------------------
// Files.

/// A temporary directory with the quickstart's files (from `teachonce demo`).
struct Fixture {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    demo_dir: PathBuf,
}

impl Fixture {
    fn new() -> Self {
        let tmp = tempfile::tempdir().expect("temp dir");
        let root = tmp.path().to_path_buf();
        let demo_dir = root.join("demo");
        teachonce(args!["demo", "--out", &demo_dir]).assert_ok("teachonce demo");
        Fixture {
            _tmp: tmp,
            root,
            demo_dir,
        }
    }
    fn demo(&self) -> PathBuf {
        self.demo_dir.join("demo.csv")
    }
    fn scene(&self) -> PathBuf {
        self.demo_dir.join("scene.json")
    }
    fn program(&self) -> PathBuf {
        self.demo_dir.join("pick-place.teach")
    }
    fn new_scene(&self, name: &str) -> PathBuf {
        self.demo_dir.join(format!("scene-{name}.json"))
    }
    /// A fresh empty directory under the fixture.
    fn dir(&self, name: &str) -> PathBuf {
        let d = self.root.join(name);
        fs::create_dir_all(&d).expect("create dir");
        d
    }
}

/// A CSV as header fields and rows of fields.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap_or_else(|| panic!("{}: empty", path.display()))
        .split(',')
        .map(str::to_string)
        .collect::<Vec<_>>();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect::<Vec<_>>())
        .collect::<Vec<_>>();
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(
            r.len(),
            header.len(),
            "{}:{}: field count",
            path.display(),
            i + 2
        );
    }
    (header, rows)
}

const TRAJECTORY_HEADER: &str = "t,x,y,z,qw,qx,qy,qz,gripper,segment";

/// Checks an adapted trajectory: header, finite values, unit quaternions,
/// increasing times and non-decreasing segments; returns its rows as f32.
fn check_trajectory(path: &Path) -> Vec<Vec<f32>> {
    let (header, rows) = read_csv(path);
    assert_eq!(header.join(","), TRAJECTORY_HEADER, "{}", path.display());
    let mut out: Vec<Vec<f32>> = Vec::with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        let line = i + 2;
        let v: Vec<f32> = r
            .iter()
            .map(|f| {
                f.parse::<f32>()
                    .unwrap_or_else(|e| panic!("{}:{line}: `{f}`: {e}", path.display()))
            })
            .collect();
        assert!(
            v.iter().all(|x| x.is_finite()),
            "{}:{line}: {r:?}",
            path.display()
        );
        let norm = v[4..8]
            .iter()
            .map(|&q| f64::from(q) * f64::from(q))
            .sum::<f64>()
            .sqrt();
        assert!(
            (norm - 1.0).abs() <= 1e-5,
            "{}:{line}: quaternion norm {norm}",
            path.display()
        );
        assert!(
            r[9].parse::<u32>().is_ok(),
            "{}:{line}: segment `{}`",
            path.display(),
            r[9]
        );
        if let Some(prev) = out.last() {
            assert!(
                v[0] > prev[0],
                "{}:{line}: time not increasing",
                path.display()
            );
            assert!(
                v[9] >= prev[9],
                "{}:{line}: segment went back",
                path.display()
            );
        }
        out.push(v);
    }
    out
}

fn data_rows(path: &Path) -> usize {
    read_csv(path).1.len()
}

/// Paths claimed by `wrote PATH: ...` lines of stdout.
fn claimed_files(stdout: &str) -> Vec<PathBuf> {
    stdout
        .lines()
        .filter_map(|l| l.strip_prefix("wrote "))
        .map(|l| PathBuf::from(l.split(": ").next().unwrap_or(l)))
        .collect()
}

fn entries(dir: &Path) -> BTreeSet<String> {
    fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| {
            e.expect("dir entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect()
}

fn check_svg(path: &Path) -> String {
    let svg = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let head = svg.trim_start();
    assert!(
        head.starts_with("<svg") || head.starts_with("<?xml"),
        "{}: starts with {:?}",
        path.display(),
        &head[..head.len().min(40)]
    );
    assert!(
        svg.trim_end().ends_with("</svg>"),
        "{}: not closed",
        path.display()
    );
    assert_eq!(svg.matches("<svg").count(), 1, "{}", path.display());
    assert!(!svg.contains("NaN"), "{}: contains NaN", path.display());
    assert!(!svg.contains("inf\""), "{}: contains inf", path.display());
    svg
}

// ---------------------------------------------------------------------------
// 1. The quickstart.

#[test]
fn demo_writes_consistent_files() {
    let fx = Fixture::new();
    let dir = &fx.demo_dir;
    // Again, to see the stdout of a run into an existing directory.
    let run = teachonce(args!["demo", "--out", dir]);
    run.assert_ok("teachonce demo (again)");
    for name in ["demo.csv", "scene.json", "pick-place.teach", "plot.svg"] {
        assert!(dir.join(name).is_file(), "{name} missing");
    }
    for claimed in claimed_files(&run.stdout) {
        assert!(claimed.is_file(), "stdout claims {}", claimed.display());
    }
    let demo_rows = data_rows(&fx.demo());
    assert!(demo_rows > 100, "demo.csv has {demo_rows} rows");
    let adapted: Vec<PathBuf> = entries(dir)
        .into_iter()
        .filter(|n| n.starts_with("adapted-") && n.ends_with(".csv"))
        .map(|n| dir.join(n))
        .collect();
    assert!(adapted.len() >= 2, "adapted CSVs: {adapted:?}");
    for path in &adapted {
        let rows = check_trajectory(path);
        assert_eq!(rows.len(), demo_rows, "{}", path.display());
    }
    // No temporary files are left behind.
    assert!(
        entries(dir).iter().all(|n| !n.ends_with(".tmp")),
        "{:?}",
        entries(dir)
    );
    check_svg(&dir.join("plot.svg"));
}

/// Renders `svg` to `png` with cairosvg and counts, per colour `#RRGGBB`, the
/// pixels near it (anti-aliased lines are not exactly their colour); prints
/// `width height count...`.
const RENDER_AND_COUNT: &str = r#"
import sys, cairosvg
from PIL import Image
svg, png, colours = sys.argv[1], sys.argv[2], sys.argv[3:]
cairosvg.svg2png(url=svg, write_to=png)
img = Image.open(png).convert("RGB")
targets = [tuple(int(c[i:i + 2], 16) for i in (1, 3, 5)) for c in colours]
counts = [0] * len(targets)
for p in img.getdata():
    for k, t in enumerate(targets):
        if sum(abs(a - b) for a, b in zip(p, t)) < 60:
            counts[k] += 1
print(img.width, img.height, *counts)
"#;

#[test]
fn demo_plot_has_a_colour_per_scene_and_renders_with_cairosvg() {
    let fx = Fixture::new();
    let svg_path = fx.demo_dir.join("plot.svg");
    let svg = check_svg(&svg_path);
    let doc = roxmltree::Document::parse(&svg).expect("plot.svg is XML");
    let scenes: BTreeSet<String> = entries(&fx.demo_dir)
        .iter()
        .filter_map(|n| n.strip_prefix("scene-")?.strip_suffix(".json"))
        .map(|n| format!("scene-{n}"))
        .collect();
    assert!(scenes.len() >= 4, "{scenes:?}");
    let colours = a_colour_per_scene(&doc, &scenes);
    // The demonstration (lines without a scene) is black, a colour no scene has.
    let demo: BTreeSet<&str> = doc
        .descendants()
        .filter(|e| e.has_tag_name("polyline") && e.attribute("data-scene").is_none())
        .filter(|e| e.attribute("stroke-opacity").is_none())
        .filter_map(|e| e.attribute("stroke"))
        .collect();
    assert_eq!(demo, BTreeSet::from(["#000000"]));
    assert!(!colours.contains("#000000"));
    assert_plain_labels(&doc);
    for text in [
        "object radius",
        "d_max (hull)",
        "speed [m/s]",
        "angular speed [rad/s]",
    ] {
        assert!(svg.contains(&format!(">{text}</text>")), "{text}");
    }

    let png = fx.root.join("plot.png");
    if render_shows_colours(&fx.root, &doc, &svg_path, &png, &colours) {
        if let Some(keep) = std::env::var_os("TEACHONCE_KEEP_PNG") {
            fs::copy(&png, keep).expect("copy the PNG");
        }
    }
}

/// Renders `svg_path` (parsed: `doc`) to `png` with cairosvg and checks the
/// picture's size and that every one of `colours` is visible in it, not just
/// named in the SVG; false (skipped) without a Python that has cairosvg.
fn render_shows_colours(
    scratch: &Path,
    doc: &roxmltree::Document<'_>,
    svg_path: &Path,
    png: &Path,
    colours: &BTreeSet<String>,
) -> bool {
    let Some(python) = python_with("cairosvg", &["cairosvg"], scratch) else {
        println!("SKIPPED: cairosvg rendering: no python with cairosvg (pip install failed)");
        eprintln!("SKIPPED: cairosvg rendering: no python with cairosvg (pip install failed)");
        return false;
    };
    let out = Command::new(&python)
        .args(["-c", RENDER_AND_COUNT])
        .arg(svg_path)
        .arg(png)
        .args(colours)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "cairosvg: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let numbers: Vec<f64> = String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .map(|v| v.parse().expect("a number"))
        .collect();
    let root = doc.root_element();
    let size = |a: &str| root.attribute(a).and_then(|v| v.parse::<f64>().ok());
    assert_eq!(numbers.first().copied(), size("width"), "{numbers:?}");
    assert_eq!(numbers.get(1).copied(), size("height"), "{numbers:?}");
    for (colour, count) in colours.iter().zip(numbers.iter().skip(2)) {
        assert!(*count > 200.0, "{colour}: {count} pixels");
    }
    true
}

/// The stroke colours of the lines carrying `attr="NAME"`, by NAME.
fn colours_by(doc: &roxmltree::Document<'_>, attr: &str) -> BTreeMap<String, BTreeSet<String>> {
    let mut colour_of: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for e in doc.descendants().filter(|e| e.has_tag_name("polyline")) {
        if let Some(name) = e.attribute(attr) {
            let stroke = e.attribute("stroke").expect("a stroke").to_string();
            colour_of
                .entry(name.to_string())
                .or_default()
                .insert(stroke);
        }
    }
    colour_of
}

/// Checks that the lines of exactly `scenes` carry `data-scene`, one stroke
/// colour each, its own; returns the colours.
fn a_colour_per_scene(
    doc: &roxmltree::Document<'_>,
    scenes: &BTreeSet<String>,
) -> BTreeSet<String> {
    let colour_of = colours_by(doc, "data-scene");
    assert_eq!(colour_of.keys().cloned().collect::<BTreeSet<_>>(), *scenes);
    let colours: BTreeSet<String> = colour_of
        .values()
        .map(|c| {
            assert_eq!(c.len(), 1, "{colour_of:?}");
            c.iter().next().cloned().unwrap_or_default()
        })
        .collect();
    assert_eq!(colours.len(), scenes.len(), "{colour_of:?}");
    colours
}

/// Labels: no stroked text or paint-order halo (converters draw it as blobs).
fn assert_plain_labels(doc: &roxmltree::Document<'_>) {
    for e in doc.descendants().filter(|e| e.has_tag_name("text")) {
        assert!(e.attribute("stroke").is_none(), "{:?}", e.text());
        assert!(e.attribute("paint-order").is_none(), "{:?}", e.text());
    }
}

#[test]
fn panel_plot_with_references_has_a_row_and_a_colour_per_scene_and_renders_with_cairosvg() {
    let fx = Fixture::new();
    let names = ["moved", "cube-turned", "robot-moved", "swapped-sides"];
    let mut a = args![
        "plot",
        fx.program(),
        "--panels",
        "-o",
        fx.root.join("panels.svg")
    ];
    for (k, name) in names.iter().enumerate() {
        a.extend(args!["--scene", fx.new_scene(name)]);
        // References for the first two scenes: the quickstart's adapted CSVs.
        if k < 2 {
            a.extend(args![
                "--reference",
                fx.demo_dir.join(format!("adapted-{name}.csv"))
            ]);
        }
    }
    teachonce(&a).assert_ok("plot --panels --reference");
    let svg_path = fx.root.join("panels.svg");
    let svg = check_svg(&svg_path);
    let doc = roxmltree::Document::parse(&svg).expect("panels.svg is XML");
    let labels: BTreeSet<String> = names.iter().map(|n| format!("scene-{n}")).collect();
    let colours = a_colour_per_scene(&doc, &labels);
    let scenes = colours_by(&doc, "data-scene");
    // Each reference in its scene's colour, translucent.
    let references = colours_by(&doc, "data-reference");
    assert_eq!(references.len(), 2, "{references:?}");
    for (scene, colour) in &references {
        assert_eq!(Some(colour), scenes.get(scene), "{scene}");
    }
    assert!(doc
        .descendants()
        .filter(|e| e.attribute("data-reference").is_some())
        .all(|e| e.attribute("stroke-opacity") == Some("0.35")));
    for label in &labels {
        for view in ["top view (x–y)", "side view (x–z)"] {
            assert!(
                svg.contains(&format!(">{label}: {view}</text>")),
                "{label} {view}"
            );
        }
    }
    for name in &names[..2] {
        assert!(
            svg.contains(&format!(">scene-{name} (reference)</text>")),
            "{name}"
        );
    }
    assert_plain_labels(&doc);
    render_shows_colours(
        &fx.root,
        &doc,
        &svg_path,
        &fx.root.join("panels.png"),
        &colours,
    );
}

// ---------------------------------------------------------------------------
// 2. + 3. learn and adapt.

/// The first data row of a CSV, parsed as f64.
fn first_row_f64(path: &Path) -> Vec<f64> {
    read_csv(path).1[0]
        .iter()
        .map(|f| f.parse::<f64>().expect("number"))
        .collect()
}

/// A demonstration row `t,x,y,z,qw,qx,qy,qz,gripper` as the program stores it: on
/// the compact encoding's grids.
fn quantised_row(row: &[f64]) -> [f32; 9] {
    let w: Vec<f32> = row.iter().map(|&v| v as f32).collect();
    let sample = teachonce_core::DemoSample {
        t: w[0],
        pose: teachonce_core::Pose {
            position: [w[1], w[2], w[3]],
            orientation: [w[4], w[5], w[6], w[7]],
        },
        gripper: w[8],
    };
    let q = teachonce_core::method::compact::quantise_sample(&sample, 0).expect("quantise");
    let [x, y, z] = q.pose.position;
    let [qw, qx, qy, qz] = q.pose.orientation;
    [q.t, x, y, z, qw, qx, qy, qz, q.gripper]
}

/// `scene` with `start` replaced (or removed).
fn scene_with_start(scene: &Path, start: Option<&[f64]>, out: &Path) {
    let mut json: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(scene).expect("scene")).expect("scene JSON");
    let obj = json.as_object_mut().expect("scene object");
    match start {
        None => {
            obj.remove("start");
        }
        Some(row) => {
            obj.insert(
                "start".into(),
                serde_json::json!({"position": &row[1..4], "orientation_wxyz": &row[4..8]}),
            );
        }
    }
    fs::write(out, serde_json::to_string_pretty(&json).expect("JSON")).expect("write scene");
}

#[test]
fn learn_and_adapt_to_the_own_scene_reproduces_the_demonstration_bit_for_bit() {
    let fx = Fixture::new();
    let work = fx.dir("work");
    let program = work.join("p.teach");
    // The recording itself (on the compact encoding's grids) is what must come
    // back: learned without conditioning
    // (a conditioned program reproduces its stored samples; tests/tests/condition.rs).
    let run = teachonce(args![
        "learn",
        fx.demo(),
        "--scene",
        fx.scene(),
        "-o",
        &program,
        "--no-condition"
    ]);
    run.assert_ok("learn");
    assert_eq!(claimed_files(&run.stdout), vec![program.clone()]);
    assert!(
        run.stdout.contains("segment 0: samples 0..="),
        "{}",
        run.stdout
    );

    let (demo_header, demo_rows) = read_csv(&fx.demo());
    assert_eq!(demo_header.join(","), "t,x,y,z,qw,qx,qy,qz,gripper");
    // The start frame is the first sample on the grids.
    let first: Vec<f64> = quantised_row(&first_row_f64(&fx.demo()))
        .iter()
        .map(|&v| f64::from(v))
        .collect();
    let no_start = work.join("no-start.json");
    let first_start = work.join("first-sample-start.json");
    scene_with_start(&fx.scene(), None, &no_start);
    scene_with_start(&fx.scene(), Some(&first), &first_start);

    for scene in [&no_start, &first_start] {
        let out = work.join("out.csv");
        let run = teachonce(args!["adapt", &program, "--scene", scene, "-o", &out]);
        run.assert_ok("adapt to the own scene");
        assert!(
            run.stdout.contains("0 of 3 frames moved"),
            "{}: {}",
            scene.display(),
            run.stdout
        );
        assert!(run.stdout.contains("x1.00"), "{}", run.stdout);
        check_trajectory(&out);
        let (header, rows) = read_csv(&out);
        assert_eq!(header.join(","), TRAJECTORY_HEADER);
        assert_eq!(rows.len(), demo_rows.len(), "{}", scene.display());
        for (i, (got, want)) in rows.iter().zip(&demo_rows).enumerate() {
            // The recording on the compact encoding's grids is what the program holds.
            let row: Vec<f64> = want.iter().map(|v| v.parse().expect("f64")).collect();
            let quantised = quantised_row(&row);
            for (c, name) in demo_header.iter().enumerate() {
                let g: f32 = got[c].parse().expect("f32");
                let w = quantised[c];
                assert_eq!(
                    g.to_bits(),
                    w.to_bits(),
                    "{}: line {}: column {name}: reproduced {} (`{}`), demonstrated {} (`{}`)",
                    scene.display(),
                    i + 2,
                    g,
                    got[c],
                    w,
                    want[c]
                );
            }
        }
        fs::remove_file(&out).expect("remove");
    }
}

/// Row `k` at `k / rate` seconds.
fn assert_on_clock(rows: &[Vec<f32>], rate: f64) {
    for (k, r) in rows.iter().enumerate() {
        let want = k as f64 / rate;
        assert!(
            (f64::from(r[0]) - want).abs() <= 1e-6,
            "row {k}: t = {} instead of {want}",
            r[0]
        );
    }
}

/// `teachonce adapt` of the fixture's program to its `moved` scene into `out`, with
/// `extra` options.
fn adapt_moved(fx: &Fixture, out: &Path, extra: &[&str]) -> Run {
    let mut args = args![
        "adapt",
        fx.program(),
        "--scene",
        fx.new_scene("moved"),
        "-o",
        out
    ];
    args.extend(extra.iter().map(OsString::from));
    teachonce(args)
}

/// Time-scaled (the default), `--rate` rows are on the clock too and end no earlier
/// than the demonstration.
#[test]
fn adapt_with_rate_time_scaled_stays_on_the_clock() {
    let fx = Fixture::new();
    let out = fx.dir("work").join("out-scaled.csv");
    let run = adapt_moved(&fx, &out, &["--rate", "100"]);
    run.assert_ok("adapt --rate 100");
    assert!(
        run.stdout.contains("time-scaled at 1000 Hz"),
        "{}",
        run.stdout
    );
    let rows = check_trajectory(&out);
    let (_, demo) = read_csv(&fx.demo());
    let last_t: f64 = demo.last().expect("rows")[0].parse().expect("t");
    assert_on_clock(&rows[..rows.len() - 1], 100.0);
    let end = f64::from(rows.last().expect("rows")[0]);
    assert!(
        end >= last_t - 1e-6,
        "ends at {end}, demonstration at {last_t}"
    );
    let bad = adapt_moved(&fx, &out, &["--rate", "300"]);
    assert!(
        !bad.status.success() && bad.stderr.contains("must divide the control rate"),
        "{}",
        bad.stderr
    );
}

/// A recording at the control rate (1 kHz, as a robot log) is too dense for the time
/// scaler as it is: `learn` thins it (default 5 ms) and it adapts; learned with
/// `--condition-min-step-ms 0`, `adapt` refuses it in one line with the fix, and
/// `--no-time-scaling` takes it as it is; resampled to 250 Hz (every 4th row) it
/// adapts either way.
#[test]
fn adapt_refuses_a_recording_too_dense_to_time_scale_with_the_fix() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let csv = |every: usize| {
        let mut text = String::from("t,x,y,z,qw,qx,qy,qz\n");
        for k in (0..=3000).step_by(every) {
            let t = k as f64 / 1000.0;
            let s = 0.5 - 0.5 * (std::f64::consts::PI * t / 3.0).cos();
            text += &format!("{t},{},{},0.3,0,1,0,0\n", 0.4 + 0.2 * s, -0.1 + 0.3 * s);
        }
        text
    };
    let scene = |x: f64| {
        format!(
            r#"{{"start": {{"position": [0.4, -0.1, 0.3], "orientation_wxyz": [0, 1, 0, 0]}}, "objects": [{{"name": "cup", "kind": "cup", "position": [{x}, 0.2, 0.3], "orientation_wxyz": [1, 0, 0, 0], "radius": 0.03}}]}}"#
        )
    };
    fs::write(dir.join("scene.json"), scene(0.6)).expect("write");
    fs::write(dir.join("far.json"), scene(0.9)).expect("write");
    for (every, min_step_ms, refused) in [(1, "0", true), (1, "5", false), (4, "0", false)] {
        let demo = dir.join(format!("demo-{every}.csv"));
        fs::write(&demo, csv(every)).expect("write");
        let program = dir.join(format!("p-{every}-{min_step_ms}.teach"));
        let learned = teachonce(args![
            "learn",
            &demo,
            "--scene",
            dir.join("scene.json"),
            "-o",
            &program,
            "--condition-min-step-ms",
            min_step_ms
        ]);
        learned.assert_ok("learn");
        let thinned = every == 1 && min_step_ms != "0";
        assert_eq!(
            !learned.stdout.contains(", 0 thinned"),
            thinned,
            "{}",
            learned.stdout
        );
        let out = dir.join("out.csv");
        let run = teachonce(args![
            "adapt",
            &program,
            "--scene",
            dir.join("far.json"),
            "-o",
            &out
        ]);
        if refused {
            assert!(!run.status.success(), "{}", run.stdout);
            assert!(
                run.stderr.lines().count() == 1
                    && run.stderr.contains("too dense")
                    && run
                        .stderr
                        .contains("fix: learn it with the default --condition-min-step-ms 5"),
                "{}",
                run.stderr
            );
            teachonce(args![
                "adapt",
                &program,
                "--scene",
                dir.join("far.json"),
                "-o",
                &out,
                "--no-time-scaling"
            ])
            .assert_ok("adapt --no-time-scaling");
        } else {
            run.assert_ok("adapt of the thinned or resampled recording");
        }
    }
}

#[test]
fn adapt_with_rate_resamples_on_the_clock_to_the_last_demonstrated_time() {
    let fx = Fixture::new();
    let out = fx.dir("work").join("out-1khz.csv");
    let run = adapt_moved(&fx, &out, &["--rate", "1000", "--no-time-scaling"]);
    run.assert_ok("adapt --rate 1000");
    assert!(run.stdout.contains("at 1000 Hz"), "{}", run.stdout);
    let rows = check_trajectory(&out);
    let (_, demo) = read_csv(&fx.demo());
    let last_t: f64 = demo.last().expect("rows")[0].parse().expect("t");
    assert_on_clock(&rows, 1000.0);
    let end = f64::from(rows.last().expect("rows")[0]);
    assert!(
        (end - last_t).abs() <= 1e-6,
        "ends at {end}, demonstration at {last_t}"
    );
    assert_eq!(rows.len(), (last_t * 1000.0).round() as usize + 1);
    // The gripper column carries the demonstrated values (0.08 open at the start),
    // on the compact encoding's grid.
    assert!((rows[0][8] - 0.08).abs() <= teachonce_core::method::compact::GRIPPER_ERROR);
}

// ---------------------------------------------------------------------------
// 4. inspect.

#[test]
fn inspect_text_json_and_scene_ratios() {
    let fx = Fixture::new();
    let n = data_rows(&fx.demo());

    let run = teachonce(args!["inspect", fx.program()]);
    run.assert_ok("inspect");
    assert!(
        run.stdout.contains(&format!("{n} samples over")),
        "{}",
        run.stdout
    );
    for needle in [
        "frames (d_max",
        "segments:",
        "bytes: file",
        "f_1 (cube `cube`)",
    ] {
        assert!(
            run.stdout.contains(needle),
            "no `{needle}`:\n{}",
            run.stdout
        );
    }

    let run = teachonce(args!["inspect", "--json", fx.program()]);
    run.assert_ok("inspect --json");
    let v: serde_json::Value = serde_json::from_str(&run.stdout).expect("inspect --json is JSON");
    assert_eq!(v["samples"].as_u64(), Some(n as u64));
    assert_eq!(v["has_gripper"].as_bool(), Some(true));
    let frames = v["frames"].as_array().expect("frames");
    assert_eq!(frames.len(), 3);
    for f in frames {
        let d_max = f["d_max"].as_f64().expect("d_max");
        assert!(d_max > 0.0, "{f}");
        assert!(f["d_blend"].as_f64().expect("d_blend") >= d_max, "{f}");
    }
    let mut segments: Vec<(u64, u64)> = v["segments"]
        .as_array()
        .expect("segments")
        .iter()
        .map(|s| {
            (
                s["first_sample"].as_u64().expect("first"),
                s["last_sample"].as_u64().expect("last"),
            )
        })
        .collect();
    assert!(!segments.is_empty());
    segments.sort_unstable();
    let mut next = 0;
    for &(first, last) in &segments {
        assert_eq!(first, next, "segments {segments:?} do not tile the samples");
        assert!(last >= first, "{segments:?}");
        next = last + 1;
    }
    assert_eq!(
        next, n as u64,
        "segments {segments:?} end before sample {n}"
    );
    let file_bytes = fs::metadata(fx.program()).expect("program").len();
    assert_eq!(v["bytes"]["file"].as_u64(), Some(file_bytes));
    assert_eq!(v["adaptations"].as_array().map(Vec::len), Some(0));

    // With scenes: the ratios of the peaks to the demonstration's.
    let moved = fx.new_scene("moved");
    let run = teachonce(args!["inspect", fx.program(), "--scene", &moved]);
    run.assert_ok("inspect --scene");
    assert!(
        run.stdout.contains("adapted to") && run.stdout.contains("frames moved"),
        "{}",
        run.stdout
    );
    let ratio_lines: Vec<&str> = run
        .stdout
        .lines()
        .filter(|l| l.trim_start().starts_with("peak "))
        .collect();
    assert_eq!(ratio_lines.len(), 4, "{}", run.stdout);
    for line in ratio_lines {
        // `peak speed  0.486 m/s  (demonstration  0.378, x1.29)`
        let numbers: Vec<f64> = line
            .split(|c: char| c.is_whitespace() || c == '(' || c == ',' || c == ')')
            .filter_map(|w| w.strip_prefix('x').unwrap_or(w).parse::<f64>().ok())
            .collect();
        assert_eq!(numbers.len(), 3, "{line}");
        let (result, demo, ratio) = (numbers[0], numbers[1], numbers[2]);
        assert!(result > 0.0 && demo > 0.0 && ratio > 0.0, "{line}");
        assert!(
            (ratio - result / demo).abs() <= 0.01 + 0.01 * ratio,
            "{line}: ratio {ratio} vs {}",
            result / demo
        );
    }
    let run = teachonce(args!["inspect", "--json", fx.program(), "--scene", &moved]);
    run.assert_ok("inspect --json --scene");
    let v: serde_json::Value = serde_json::from_str(&run.stdout).expect("JSON");
    let a = &v["adaptations"][0];
    assert_eq!(a["moved_frames"].as_u64(), Some(3), "{a}");
    assert!(
        a["ratio"]["peak_speed"].as_f64().expect("ratio") > 0.0,
        "{a}"
    );
}

// ---------------------------------------------------------------------------
// 6. plot, 7. eval.

#[test]
fn plot_with_two_scenes_names_both() {
    let fx = Fixture::new();
    let out = fx.dir("work").join("two.svg");
    let run = teachonce(args![
        "plot",
        fx.program(),
        "--scene",
        fx.new_scene("moved"),
        "--scene",
        fx.new_scene("cube-turned"),
        "-o",
        &out
    ]);
    run.assert_ok("plot");
    assert_eq!(claimed_files(&run.stdout), vec![out.clone()]);
    assert!(run.stdout.contains("3 trajectories"), "{}", run.stdout);
    let svg = check_svg(&out);
    for name in ["scene-moved", "scene-cube-turned"] {
        assert!(svg.contains(name), "the plot does not mention {name}");
    }
    assert!(!svg.contains("scene-swapped-sides"));
}

#[test]
fn eval_on_generated_task_reports_exact_self_mappings() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let task = tmp.path().join("pick");
    fs::create_dir(&task).expect("dir");
    for k in 0..4 {
        let g = PickPlace {
            seed: k,
            ..Default::default()
        };
        fs::write(
            task.join(format!("s{k}.csv")),
            format_demo(&g.demonstration()),
        )
        .expect("write demo");
        fs::write(
            task.join(format!("s{k}.scene.json")),
            format_scene(&g.scene()),
        )
        .expect("write scene");
    }
    // A CSV without scene is ignored.
    fs::write(task.join("notes.csv"), "not a demonstration\n").expect("write");

    let run = teachonce(args!["eval", &task]);
    run.assert_ok("eval");
    let rows: Vec<Vec<&str>> = run
        .stdout
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|w| w.first() == Some(&"pick"))
        .collect();
    assert_eq!(rows.len(), 2, "{}", run.stdout);
    let models: BTreeSet<&str> = rows.iter().map(|w| w[1]).collect();
    assert_eq!(models, BTreeSet::from(["stretch", "two-frame"]));
    for w in &rows {
        assert_eq!(w.len(), 9, "{w:?}");
        assert_eq!(w[2], "12", "pairs: {w:?}");
        assert_eq!(w[3], "0", "failed: {w:?}");
        let msd: f64 = w[4].parse().expect("mean MSD");
        assert!(msd.is_finite() && msd > 0.0 && msd < 0.1, "{w:?}");
        assert_eq!(w[8], "exact", "self check: {w:?}");
    }

    let run = teachonce(args!["eval", "--json", "--transfer", "two-frame", &task]);
    run.assert_ok("eval --json");
    let v: serde_json::Value = serde_json::from_str(&run.stdout).expect("JSON");
    let results = v.as_array().expect("array");
    assert_eq!(results.len(), 1);
    assert_eq!(results[0]["model"], "two-frame");
    assert_eq!(results[0]["pairs"], 12);
    assert_eq!(results[0]["failed"], 0);
    assert_eq!(results[0]["self_mappings_exact"], true);
    // One row per ordered pair A != B, each once; their MSD and R^2 give the means.
    let pair_rows = results[0]["pair_rows"].as_array().expect("pair_rows");
    let pairs: BTreeSet<(String, String)> = pair_rows
        .iter()
        .map(|r| {
            assert_eq!(r["task"], "pick", "{r}");
            assert_eq!(r["model"], "two-frame", "{r}");
            let name = |k: &str| r[k].as_str().expect("a file name").to_string();
            (name("demonstration_a"), name("demonstration_b"))
        })
        .collect();
    let files: Vec<String> = (0..4).map(|k| format!("s{k}.csv")).collect();
    let expected: BTreeSet<(String, String)> = files
        .iter()
        .flat_map(|a| {
            files
                .iter()
                .filter(move |b| *b != a)
                .map(move |b| (a.clone(), b.clone()))
        })
        .collect();
    assert_eq!(pair_rows.len(), 12);
    assert_eq!(pairs, expected);
    let mean = |k: &str| {
        pair_rows
            .iter()
            .map(|r| r[k].as_f64().expect("a number"))
            .sum::<f64>()
            / 12.0
    };
    let close = |a: f64, b: &serde_json::Value| (a - b.as_f64().expect("a number")).abs() < 1e-9;
    assert!(close(mean("msd"), &results[0]["mean_msd"]), "{v}");
    assert!(close(mean("r2"), &results[0]["mean_r2"]), "{v}");
}

#[test]
fn learn_and_adapt_json_report_what_they_wrote() {
    let fx = Fixture::new();
    let out = fx.dir("json");
    let program = out.join("p.teach");
    let run = teachonce(args![
        "learn",
        fx.demo(),
        "--scene",
        fx.scene(),
        "-o",
        &program,
        "--json"
    ]);
    run.assert_ok("learn --json");
    let v: serde_json::Value = serde_json::from_str(&run.stdout).expect("one JSON object");
    assert_eq!(v["output"], program.display().to_string());
    assert_eq!(v["bytes"], fs::metadata(&program).expect("program").len());
    assert_eq!(v["samples"], data_rows(&fx.demo()));
    assert_eq!(v["conditioned"], true);
    assert_eq!(v["conditioning"]["samples_in"], data_rows(&fx.demo()));
    assert_eq!(v["warnings"].as_array().map(Vec::len), Some(0));
    // The segments tile the samples, as `inspect --json` gives them.
    let inspect = teachonce(args!["inspect", &program, "--json"]);
    inspect.assert_ok("inspect --json");
    let i: serde_json::Value = serde_json::from_str(&inspect.stdout).expect("JSON");
    assert_eq!(v["segments"], i["segments"]);
    assert_eq!(
        v["frames"].as_u64(),
        i["frames"].as_array().map(|f| f.len() as u64)
    );
    let segments = v["segments"].as_array().expect("segments");
    assert!(segments.len() >= 3, "{v}");
    assert_eq!(segments[0]["first_sample"], 0);
    assert_eq!(
        segments.last().expect("one")["last_sample"].as_u64(),
        v["samples"].as_u64().map(|n| n - 1)
    );

    let csv = out.join("moved.csv");
    let run = teachonce(args![
        "adapt",
        &program,
        "--scene",
        fx.new_scene("moved"),
        "-o",
        &csv,
        "--json"
    ]);
    run.assert_ok("adapt --json");
    let a: serde_json::Value = serde_json::from_str(&run.stdout).expect("one JSON object");
    let (_, rows) = read_csv(&csv);
    assert_eq!(a["rows"], rows.len());
    assert_eq!(a["time_scaled"], true);
    assert!(a["moved_frames"].as_u64().is_some_and(|m| m >= 1), "{a}");
    assert_eq!(a["frames"], v["frames"]);
    let t = |row: &Vec<String>| row[0].parse::<f64>().expect("t");
    let span = t(rows.last().expect("rows")) - t(&rows[0]);
    let f = |k: &str| a[k].as_f64().expect("a number");
    assert!((f("duration_s") - span).abs() < 1e-3, "{a}");
    assert!((f("duration_ratio") - f("duration_s") / f("demonstration_duration_s")).abs() < 1e-6);
    for peak in [
        "peak_speed",
        "peak_angular_speed",
        "peak_acceleration",
        "peak_angular_acceleration",
    ] {
        let (r, d) = (
            a["peaks"][peak].as_f64(),
            a["demonstration_peaks"][peak].as_f64(),
        );
        let (r, d) = (r.expect("peak"), d.expect("peak"));
        assert!(r > 0.0 && d > 0.0, "{peak}: {a}");
        assert!(
            (a["peak_ratios"][peak].as_f64().expect("ratio") - r / d).abs() < 1e-4,
            "{peak}"
        );
    }
    // Time scaling keeps the speed within the demonstration's.
    assert!(
        a["peak_ratios"]["peak_speed"].as_f64().expect("ratio") <= 1.01,
        "{a}"
    );
    assert_eq!(a["warnings"].as_array().map(Vec::len), Some(0));
}

// ---------------------------------------------------------------------------
// 5. Bad inputs.

/// Where the message must point.
#[derive(Clone, Copy, Debug)]
enum At {
    /// Only the culprit's name.
    Name,
    /// `NAME:LINE:`.
    Line(usize),
    /// `NAME:LINE:COLUMN:`.
    LineColumn(usize),
}

/// Runs a failing command twice, once without and once with a pre-existing
/// output file `out` (when there is one), and checks the failure each time.
fn expect_failure(what: &str, args: &[OsString], out: Option<&Path>, culprit: &str, at: At) {
    if let Some(out) = out {
        let dir = out.parent().expect("output dir");
        fs::create_dir_all(dir).expect("output dir");
        let _ = fs::remove_file(out);
        let before = entries(dir);
        let run = teachonce(args);
        check_failure(what, &run, culprit, at);
        assert!(
            !out.exists(),
            "{what}: {} was written despite the error",
            out.display()
        );
        assert_eq!(entries(dir), before, "{what}: files left in the output dir");

        let precious = b"precious content, must survive\n".to_vec();
        fs::write(out, &precious).expect("pre-existing output");
        let run = teachonce(args);
        check_failure(&format!("{what} (output exists)"), &run, culprit, at);
        assert_eq!(
            fs::read(out).expect("output still there"),
            precious,
            "{what}: the existing output file was changed"
        );
        let mut with_out = before.clone();
        with_out.insert(
            out.file_name()
                .expect("name")
                .to_string_lossy()
                .into_owned(),
        );
        assert_eq!(
            entries(dir),
            with_out,
            "{what}: files left in the output dir"
        );
        fs::remove_file(out).expect("remove");
    } else {
        let run = teachonce(args);
        check_failure(what, &run, culprit, at);
    }
}

fn check_failure(what: &str, run: &Run, culprit: &str, at: At) {
    let ctx = || format!("{what}\nstdout:\n{}\nstderr:\n{}", run.stdout, run.stderr);
    assert!(!run.stderr.contains("panicked"), "{}", ctx());
    let code = run.status.code();
    assert!(
        matches!(code, Some(c) if c != 0),
        "exit {code:?}: {}",
        ctx()
    );
    assert_eq!(run.stderr.lines().count(), 1, "not one line: {}", ctx());
    assert!(run.stderr.ends_with('\n'), "{}", ctx());
    let line = run.stderr.trim_end();
    assert!(line.starts_with("teachonce: error: "), "{}", ctx());
    assert!(
        line.contains(culprit),
        "does not name `{culprit}`: {}",
        ctx()
    );
    match at {
        At::Name => {}
        At::Line(n) => assert!(
            line.contains(&format!("{culprit}:{n}:")),
            "does not point at `{culprit}:{n}:`: {}",
            ctx()
        ),
        At::LineColumn(n) => {
            let prefix = format!("{culprit}:{n}:");
            let rest = line
                .split_once(&prefix)
                .map(|(_, rest)| rest)
                .unwrap_or_else(|| panic!("does not point at `{prefix}COLUMN:`: {}", ctx()));
            let column = rest.split(':').next().unwrap_or("");
            assert!(
                column.parse::<usize>().is_ok_and(|c| c > 0),
                "no column after `{prefix}`: {}",
                ctx()
            );
        }
    }
    assert_eq!(line.matches("fix:").count(), 1, "one `fix:`: {}", ctx());
    assert!(
        line.split("fix:")
            .nth(1)
            .is_some_and(|f| f.trim().len() > 5),
        "empty fix: {}",
        ctx()
    );
    assert!(!run.stdout.contains("wrote"), "claims an output: {}", ctx());
}

/// 1-based number of the first line of `text` containing `needle`.
fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("`{needle}` not in the text"))
        + 1
}

/// CSV `text` with the fields of line `line` (1-based) changed by `edit`.
fn edit_line(text: &str, line: usize, edit: impl FnOnce(&mut Vec<String>)) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut fields: Vec<String> = lines[line - 1].split(',').map(str::to_string).collect();
    edit(&mut fields);
    lines[line - 1] = fields.join(",");
    lines.join("\n") + "\n"
}

#[test]
fn bad_demonstrations_are_refused_with_file_line_and_fix() {
    let fx = Fixture::new();
    let text = fs::read_to_string(fx.demo()).expect("demo");
    let bad = fx.dir("bad");
    let out = fx.dir("out").join("program.teach");
    const L: usize = 101;

    let drop_qz: String = text
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(7);
            f.join(",") + "\n"
        })
        .collect();
    let swapped = {
        let mut lines: Vec<&str> = text.lines().collect();
        lines.swap(L - 2, L - 1);
        lines.join("\n") + "\n"
    };
    let cases: Vec<(&str, String, usize)> = vec![
        ("missing-qz.csv", drop_qz, 1),
        (
            "nan-value.csv",
            edit_line(&text, L, |f| f[2] = "NaN".into()),
            L,
        ),
        (
            "zero-quaternion.csv",
            edit_line(&text, L, |f| {
                for q in &mut f[4..8] {
                    *q = "0".into();
                }
            }),
            L,
        ),
        (
            "non-unit-quaternion.csv",
            edit_line(&text, L, |f| {
                f[4] = "0.5".into();
                f[5] = "0.5".into();
                f[6] = "0.5".into();
                f[7] = "0.0".into();
            }),
            L,
        ),
        ("unsorted-times.csv", swapped, L),
        (
            "duplicate-times.csv",
            edit_line(&text, L, |f| {
                f[0] = text
                    .lines()
                    .nth(L - 2)
                    .expect("line")
                    .split(',')
                    .next()
                    .expect("t")
                    .into();
            }),
            L,
        ),
    ];
    for (name, content, line) in cases {
        let path = bad.join(name);
        fs::write(&path, content).expect("write");
        expect_failure(
            name,
            &args!["learn", &path, "--scene", fx.scene(), "-o", &out],
            Some(&out),
            name,
            At::Line(line),
        );
    }
}

/// `rows` samples of a slow straight motion with the identity orientation.
fn long_demo(rows: usize) -> String {
    let mut s = String::from("t,x,y,z,qw,qx,qy,qz\n");
    for k in 0..rows {
        let u = k as f64 / rows as f64;
        s.push_str(&format!(
            "{:?},{:?},0.0,{:?},1,0,0,0\n",
            k as f64 * 0.01,
            0.3 + 0.2 * u,
            0.45 - 0.4 * u
        ));
    }
    s
}

#[test]
fn too_many_samples_are_refused_and_the_capacity_is_reachable() {
    assert_eq!(MAX_SAMPLES, 16_384);
    let fx = Fixture::new();
    let bad = fx.dir("bad");
    let out = fx.dir("out").join("program.teach");
    let path = bad.join("too-long.csv");
    fs::write(&path, long_demo(MAX_SAMPLES + 1)).expect("write");
    expect_failure(
        "too many samples",
        &args!["learn", &path, "--scene", fx.scene(), "-o", &out],
        Some(&out),
        "too-long.csv",
        At::Line(MAX_SAMPLES + 2),
    );
    let run = teachonce(args!["learn", &path, "--scene", fx.scene(), "-o", &out]);
    assert!(
        run.stderr.contains(&format!("{MAX_SAMPLES}")),
        "{}",
        run.stderr
    );

    let path = bad.join("just-fits.csv");
    fs::write(&path, long_demo(MAX_SAMPLES)).expect("write");
    let run = teachonce(args!["learn", &path, "--scene", fx.scene(), "-o", &out]);
    run.assert_ok("learn at capacity");
    assert!(
        run.stdout.contains(&format!("{MAX_SAMPLES} samples")),
        "{}",
        run.stdout
    );
}

/// The quickstart scene with `edit` applied, as JSON text written by
/// `format_scene` (one field per line, so a field's line is easy to find).
fn edited_scene(scene: &SceneFile, edit: impl FnOnce(&mut SceneFile)) -> String {
    let mut s = scene.clone();
    edit(&mut s);
    format_scene(&s)
}

#[test]
fn bad_scenes_are_refused_with_file_line_and_fix() {
    let fx = Fixture::new();
    let bad = fx.dir("bad");
    let out_csv = fx.dir("out").join("adapted.csv");
    let out_teach = fx.dir("out2").join("program.teach");
    let scene = PickPlace::default().scene();
    // The generator writes the same scene as the quickstart's scene.json.
    assert_eq!(
        format_scene(&scene),
        fs::read_to_string(fx.scene()).expect("scene")
    );

    // An object of a kind the program does not know, refused under
    // --strict-objects (ignored with a note otherwise: tests/tests/select.rs).
    let text = edited_scene(&scene, |s| s.objects[1].kind = "banana".into());
    let path = bad.join("unknown-kind.json");
    fs::write(&path, &text).expect("write");
    let strict = args![
        "adapt",
        fx.program(),
        "--scene",
        &path,
        "-o",
        &out_csv,
        "--strict-objects"
    ];
    expect_failure(
        "unknown kind",
        &strict,
        Some(&out_csv),
        "unknown-kind.json",
        At::Line(line_of(&text, "\"banana\"")),
    );
    let run = teachonce(&strict);
    assert!(run.stderr.contains("banana"), "{}", run.stderr);

    // An object the program needs is missing.
    let text = edited_scene(&scene, |s| {
        s.objects.remove(1);
    });
    let path = bad.join("missing-object.json");
    fs::write(&path, &text).expect("write");
    expect_failure(
        "missing object",
        &args!["adapt", fx.program(), "--scene", &path, "-o", &out_csv],
        Some(&out_csv),
        "missing-object.json",
        At::Line(line_of(&text, "\"objects\"")),
    );
    let run = teachonce(args![
        "adapt",
        fx.program(),
        "--scene",
        &path,
        "-o",
        &out_csv
    ]);
    assert!(run.stderr.contains("pad"), "{}", run.stderr);

    // A bad quaternion, both when learning and when adapting.
    let text = edited_scene(&scene, |s| {
        s.objects[1].pose.orientation_wxyz = [0.5, 0.0, 0.0, 0.0];
    });
    let path = bad.join("bad-quaternion.json");
    fs::write(&path, &text).expect("write");
    let line = text
        .lines()
        .enumerate()
        .filter(|(_, l)| l.contains("orientation_wxyz"))
        .nth(2)
        .map(|(i, _)| i + 1)
        .expect("third orientation");
    expect_failure(
        "bad quaternion (adapt)",
        &args!["adapt", fx.program(), "--scene", &path, "-o", &out_csv],
        Some(&out_csv),
        "bad-quaternion.json",
        At::LineColumn(line),
    );
    expect_failure(
        "bad quaternion (learn)",
        &args!["learn", fx.demo(), "--scene", &path, "-o", &out_teach],
        Some(&out_teach),
        "bad-quaternion.json",
        At::LineColumn(line),
    );
    let text = edited_scene(&scene, |s| {
        s.objects[0].pose.orientation_wxyz = [0.0; 4];
    });
    let path = bad.join("zero-quaternion.json");
    fs::write(&path, &text).expect("write");
    expect_failure(
        "zero quaternion in a scene",
        &args!["adapt", fx.program(), "--scene", &path, "-o", &out_csv],
        Some(&out_csv),
        "zero-quaternion.json",
        At::LineColumn(line_of(&text, "[0.0, 0.0, 0.0, 0.0]")),
    );

    // JSON syntax errors: a missing colon, a trailing comma, a cut-off file.
    let good = format_scene(&scene);
    let missing_colon = good.replacen("\"objects\":", "\"objects\"", 1);
    let trailing_comma = good.replacen("\"radius\": 0.05", "\"radius\": 0.05,", 1);
    let cut = good[..good.len() / 2].to_string();
    for (name, text, line) in [
        (
            "missing-colon.json",
            &missing_colon,
            line_of(&missing_colon, "\"objects\""),
        ),
        (
            "trailing-comma.json",
            &trailing_comma,
            line_of(&trailing_comma, "\"radius\": 0.05,") + 1,
        ),
        ("cut-off.json", &cut, cut.lines().count()),
    ] {
        let path = bad.join(name);
        fs::write(&path, text).expect("write");
        expect_failure(
            name,
            &args!["adapt", fx.program(), "--scene", &path, "-o", &out_csv],
            Some(&out_csv),
            name,
            At::LineColumn(line),
        );
        expect_failure(
            &format!("{name} (learn)"),
            &args!["learn", fx.demo(), "--scene", &path, "-o", &out_teach],
            Some(&out_teach),
            name,
            At::LineColumn(line),
        );
    }
}

#[test]
fn missing_input_files_are_named() {
    let fx = Fixture::new();
    let out_csv = fx.dir("out").join("adapted.csv");
    let out_teach = fx.dir("out2").join("program.teach");
    let out_svg = fx.dir("out3").join("plot.svg");
    let nowhere = fx.root.join("nowhere");
    let no_csv = nowhere.join("no-such-demo.csv");
    let no_scene = nowhere.join("no-such-scene.json");
    let no_program = nowhere.join("no-such-program.teach");
    let p = fx.program();
    let cases: Vec<(&str, Vec<OsString>, Option<&Path>, &str)> = vec![
        (
            "learn: no demo",
            args!["learn", &no_csv, "--scene", fx.scene(), "-o", &out_teach],
            Some(&out_teach),
            "no-such-demo.csv",
        ),
        (
            "learn: no scene",
            args!["learn", fx.demo(), "--scene", &no_scene, "-o", &out_teach],
            Some(&out_teach),
            "no-such-scene.json",
        ),
        (
            "adapt: no program",
            args!["adapt", &no_program, "--scene", fx.scene(), "-o", &out_csv],
            Some(&out_csv),
            "no-such-program.teach",
        ),
        (
            "adapt: no scene",
            args!["adapt", &p, "--scene", &no_scene, "-o", &out_csv],
            Some(&out_csv),
            "no-such-scene.json",
        ),
        (
            "inspect: no program",
            args!["inspect", &no_program],
            None,
            "no-such-program.teach",
        ),
        (
            "inspect: no scene",
            args!["inspect", &p, "--scene", &no_scene],
            None,
            "no-such-scene.json",
        ),
        (
            "plot: no scene",
            args![
                "plot",
                &p,
                "--scene",
                fx.new_scene("moved"),
                "--scene",
                &no_scene,
                "-o",
                &out_svg
            ],
            Some(&out_svg),
            "no-such-scene.json",
        ),
        (
            "eval: no directory",
            args!["eval", nowhere.join("no-such-task")],
            None,
            "no-such-task",
        ),
        (
            "adapt: output directory missing",
            args![
                "adapt",
                &p,
                "--scene",
                fx.scene(),
                "-o",
                nowhere.join("adapted.csv")
            ],
            None,
            "adapted.csv",
        ),
        (
            "learn: output directory missing",
            args![
                "learn",
                fx.demo(),
                "--scene",
                fx.scene(),
                "-o",
                nowhere.join("p.teach")
            ],
            None,
            "p.teach",
        ),
        (
            "plot: output directory missing",
            args!["plot", &p, "-o", nowhere.join("p.svg")],
            None,
            "p.svg",
        ),
    ];
    for (what, args, out, culprit) in cases {
        expect_failure(what, &args, out, culprit, At::Name);
    }
    assert!(!nowhere.exists(), "a command created {}", nowhere.display());
}

#[test]
fn bad_rates_are_refused_before_anything_is_read() {
    let fx = Fixture::new();
    let out = fx.dir("out").join("adapted.csv");
    let p = fx.program();
    let s = fx.new_scene("moved");
    let cases: Vec<Vec<OsString>> = vec![
        args!["adapt", &p, "--scene", &s, "-o", &out, "--rate", "0"],
        args!["adapt", &p, "--scene", &s, "-o", &out, "--rate", "-5"],
        args!["adapt", &p, "--scene", &s, "-o", &out, "--rate=-5"],
        args!["adapt", &p, "--scene", &s, "-o", &out, "--rate", "NaN"],
        args!["adapt", &p, "--scene", &s, "-o", &out, "--rate", "inf"],
        args!["adapt", &p, "--scene", &s, "-o", &out, "--rate", "1e-300"],
    ];
    for args in cases {
        let what = format!("{:?}", &args[args.len() - 2..]);
        expect_failure(&what, &args, Some(&out), "--rate", At::Name);
    }
}

/// `--start` takes `rigid`, `turn` or `turn=S` with S from 0 to 1, and not beside
/// `--paper` (which fixes the paper's rigid start frame): clap refuses the rest,
/// naming the option, before anything is written.
#[test]
fn bad_start_mappings_are_refused_before_anything_is_written() {
    let fx = Fixture::new();
    let out = fx.dir("out").join("adapted.csv");
    let p = fx.program();
    let s = fx.new_scene("moved");
    let cases: Vec<Vec<OsString>> = vec![
        args!["adapt", &p, "--scene", &s, "-o", &out, "--start", "turn=1.5"],
        args![
            "adapt",
            &p,
            "--scene",
            &s,
            "-o",
            &out,
            "--start",
            "turn=-0.1"
        ],
        args!["adapt", &p, "--scene", &s, "-o", &out, "--start", "turn=NaN"],
        args!["adapt", &p, "--scene", &s, "-o", &out, "--start", "twist"],
        args!["adapt", &p, "--scene", &s, "-o", &out, "--paper", "--start", "rigid"],
    ];
    for args in cases {
        let what = format!("{:?}", &args[args.len() - 2..]);
        let run = teachonce(&args);
        assert!(
            matches!(run.status.code(), Some(c) if c != 0),
            "{what}: exit {:?}",
            run.status
        );
        assert!(run.stderr.contains("--start"), "{what}: {}", run.stderr);
        assert!(!run.stderr.contains("panicked"), "{what}: {}", run.stderr);
        assert!(!out.exists(), "{what}: {} was written", out.display());
    }
    for start in ["rigid", "turn", "turn=0", "turn=1"] {
        teachonce(args![
            "adapt", &p, "--scene", &s, "-o", &out, "--start", start
        ])
        .assert_ok(&format!("--start {start}"));
        check_trajectory(&out);
    }
}

/// A small program (53 samples) so that every 3rd truncation can be tried.
fn small_program(fx: &Fixture) -> (PathBuf, Vec<u8>) {
    let dir = fx.dir("small");
    let g = PickPlace {
        rate_hz: 4.0,
        ..Default::default()
    };
    let demo = dir.join("small.csv");
    let scene = dir.join("small.scene.json");
    fs::write(&demo, format_demo(&g.demonstration())).expect("write");
    fs::write(&scene, format_scene(&g.scene())).expect("write");
    let program = dir.join("small.teach");
    teachonce(args!["learn", &demo, "--scene", &scene, "-o", &program]).assert_ok("learn small");
    let bytes = fs::read(&program).expect("program");
    assert!(bytes.len() < 4000, "{} bytes", bytes.len());
    // The small program works.
    let out = dir.join("ok.csv");
    teachonce(args![
        "adapt",
        &program,
        "--scene",
        fx.new_scene("moved"),
        "-o",
        &out
    ])
    .assert_ok("adapt small");
    (program, bytes)
}

/// Runs `check(worker, item)` over `items` on a few threads.
fn in_parallel<T: Sync>(items: &[T], check: impl Fn(usize, &T) + Sync) {
    let workers = 4;
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                let check = &check;
                scope.spawn(move || {
                    for item in items.iter().skip(w).step_by(workers) {
                        check(w, item);
                    }
                })
            })
            .collect();
        for h in handles {
            if let Err(e) = h.join() {
                std::panic::resume_unwind(e);
            }
        }
    });
}

#[test]
fn truncated_programs_are_refused() {
    let fx = Fixture::new();
    let (_, bytes) = small_program(&fx);
    let scene = fx.new_scene("moved");
    let lengths: Vec<usize> = (0..bytes.len()).step_by(3).collect();
    assert!(lengths.len() > 300, "{} bytes", bytes.len());
    in_parallel(&lengths, |w, &len| {
        let dir = fx.dir(&format!("trunc-{w}"));
        let name = format!("truncated-{len}.teach");
        let path = dir.join(&name);
        fs::write(&path, &bytes[..len]).expect("write");
        let out = fx.root.join(format!("trunc-out-{w}")).join("adapted.csv");
        expect_failure(
            &name,
            &args!["adapt", &path, "--scene", &scene, "-o", &out],
            Some(&out),
            &name,
            At::Name,
        );
        fs::remove_file(&path).expect("remove");
    });
    // A zero-length file, through every command that reads programs.
    let empty = fx.dir("empty").join("empty.teach");
    fs::write(&empty, b"").expect("write");
    let out = fx.dir("empty-out").join("out.csv");
    let svg = fx.dir("empty-out-svg").join("out.svg");
    expect_failure(
        "empty program (adapt)",
        &args!["adapt", &empty, "--scene", &scene, "-o", &out],
        Some(&out),
        "empty.teach",
        At::Name,
    );
    expect_failure(
        "empty program (inspect)",
        &args!["inspect", &empty],
        None,
        "empty.teach",
        At::Name,
    );
    expect_failure(
        "empty program (plot)",
        &args!["plot", &empty, "-o", &svg],
        Some(&svg),
        "empty.teach",
        At::Name,
    );
}

#[test]
fn corrupted_and_foreign_programs_are_refused() {
    let fx = Fixture::new();
    let (_, bytes) = small_program(&fx);
    let scene = fx.new_scene("moved");
    let n = bytes.len();
    // One flipped byte: every header and checksum byte, and every 5th byte between.
    let mut positions: Vec<usize> = (0..20).chain(n - 4..n).collect();
    positions.extend((20..n - 4).step_by(5));
    in_parallel(&positions, |w, &pos| {
        let mut b = bytes.clone();
        b[pos] ^= if pos % 2 == 0 { 0xff } else { 0x01 };
        let dir = fx.dir(&format!("flip-{w}"));
        let name = format!("flipped-{pos}.teach");
        let path = dir.join(&name);
        fs::write(&path, &b).expect("write");
        let out = fx.root.join(format!("flip-out-{w}")).join("adapted.csv");
        expect_failure(
            &name,
            &args!["adapt", &path, "--scene", &scene, "-o", &out],
            Some(&out),
            &name,
            At::Name,
        );
        fs::remove_file(&path).expect("remove");
    });

    // Foreign files given as a program.
    let foreign = fx.dir("foreign");
    let mut appended = bytes.clone();
    appended.push(b'\n');
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("demo-as-program.csv", fs::read(fx.demo()).expect("demo")),
        (
            "scene-as-program.json",
            fs::read(fx.scene()).expect("scene"),
        ),
        (
            "plot-as-program.svg",
            fs::read(fx.demo_dir.join("plot.svg")).expect("svg"),
        ),
        ("png-like.teach", b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec()),
        ("magic-only.teach", b"TEACHONC".to_vec()),
        ("appended.teach", appended),
    ];
    let out = fx.dir("foreign-out").join("adapted.csv");
    for (name, content) in cases {
        let path = foreign.join(name);
        fs::write(&path, content).expect("write");
        expect_failure(
            name,
            &args!["adapt", &path, "--scene", &scene, "-o", &out],
            Some(&out),
            name,
            At::Name,
        );
        expect_failure(
            &format!("{name} (inspect)"),
            &args!["inspect", "--json", &path],
            None,
            name,
            At::Name,
        );
    }
}
