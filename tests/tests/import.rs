//! `teachonce import` on ROS 2 bags written by an independent writer, the MCAP
//! project's own (`mcap-ros2-support` from PyPI, tests/bags/write_bag.py), from a
//! known ground truth: the quickstart's demonstration and scene, put in the bag as
//! a tf tree of static and moving transforms with transforms out of order, repeated
//! and repeated with wrong values (tf2 keeps the first), a JointState gripper and a
//! PoseStamped topic. The imported CSV and scene must equal the ground truth within
//! [`TOLERANCE`], then learn and adapt as the ground truth does; every refusal is
//! one line and writes nothing.

use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use teachonce::format::demo_csv::{read_demo, Demo};
use teachonce::format::scene::{read_scene, PoseF64, SceneFile};
use teachonce_tests::binary::teachonce_bin;
use teachonce_tests::python::python_with;

/// Metres, and quaternion components: a float32 ulp at 8 m (the importer computes
/// in f64 and writes every digit, so the actual error is about 1e-15; the program
/// stores f32).
const TOLERANCE: f64 = 1e-6;
/// The slide of the objects in the bag (write_bag.py's `SLIDE`), m/s along x.
const SLIDE: f64 = 0.1;

/// Exit status, stdout, stderr.
fn teachonce(args: &[OsString]) -> (bool, String, String) {
    let out = Command::new(teachonce_bin())
        .args(args)
        .output()
        .expect("cannot start teachonce");
    let text = |b: Vec<u8>| String::from_utf8(b).expect("UTF-8");
    (out.status.success(), text(out.stdout), text(out.stderr))
}

macro_rules! args {
    ($($a:expr),* $(,)?) => {
        Vec::<OsString>::from([$(OsString::from($a)),*])
    };
}

fn ok(args: &[OsString]) -> String {
    let (success, stdout, stderr) = teachonce(args);
    assert!(success, "{args:?}\n{stdout}\n{stderr}");
    stdout
}

/// The ground truth (the quickstart's files) and the bags written from it, or
/// `None` without a Python that has the writer.
struct Bags {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
}

impl Bags {
    fn new() -> Option<Self> {
        let tmp = tempfile::tempdir().expect("temp dir");
        let dir = tmp.path().to_path_buf();
        ok(&args!["demo", "--out", dir.join("truth")]);
        let Some(python) = python_with(
            "mcap_ros2.writer",
            &["mcap==1.6.0", "mcap-ros2-support==0.6.0"],
            &dir,
        ) else {
            println!("SKIPPED: no python with mcap-ros2-support (pip install failed)");
            eprintln!("SKIPPED: no python with mcap-ros2-support (pip install failed)");
            return None;
        };
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/write_bag.py");
        for (bag, mode) in [
            ("bag.mcap", "good"),
            ("lz4.mcap", "lz4"),
            ("plain.mcap", "none"),
            ("json-tf.mcap", "json-tf"),
            ("cdr-bomb.mcap", "cdr-bomb"),
        ] {
            let out = Command::new(&python)
                .arg(&script)
                .arg(dir.join("truth/demo.csv"))
                .arg(dir.join("truth/scene.json"))
                .arg(dir.join(bag))
                .args(["--mode", mode])
                .output()
                .expect("run python");
            assert!(
                out.status.success(),
                "write_bag.py: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        Some(Bags { _tmp: tmp, dir })
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn truth(&self) -> (Demo, SceneFile) {
        (
            read_demo(&self.path("truth/demo.csv")).expect("truth CSV"),
            read_scene(&self.path("truth/scene.json")).expect("truth scene"),
        )
    }

    /// `import bag.mcap` with the gripper and both objects.
    fn import(&self, extra: &[OsString]) -> String {
        self.import_from("bag.mcap", extra)
    }

    /// `import BAG` with the gripper and both objects.
    fn import_from(&self, bag: &str, extra: &[OsString]) -> String {
        let mut a = args![
            "import",
            self.path(bag),
            "--base-frame",
            "base",
            "--gripper-joint",
            "finger_joint",
            "--gripper-scale",
            "2",
            "--object",
            "cube=cube_link:cube:0.025",
            "--object",
            "pad=pad_link:pad:0.05",
        ];
        a.extend_from_slice(extra);
        ok(&a)
    }
}

fn close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= TOLERANCE, "{what}: {a:?} against {b:?}");
    }
}

fn close_pose(a: &PoseF64, b: &PoseF64, what: &str) {
    close(&a.position, &b.position, what);
    close(&a.orientation_wxyz, &b.orientation_wxyz, what);
}

/// The demonstration's rows `from..` with the times from the first of them.
fn assert_rows_equal(imported: &Demo, truth: &Demo, from: usize) {
    assert_eq!(imported.has_gripper, truth.has_gripper);
    let t0 = truth.rows[from].t;
    for (k, (a, b)) in imported.rows.iter().zip(&truth.rows[from..]).enumerate() {
        let what = format!("row {k}");
        assert!(
            (a.t - (b.t - t0)).abs() <= 1e-9,
            "{what}: t {} {}",
            a.t,
            b.t
        );
        close(&a.position, &b.position, &what);
        close(&a.orientation_wxyz, &b.orientation_wxyz, &what);
        close(
            &[a.gripper.unwrap_or(f64::NAN)],
            &[b.gripper.unwrap_or(f64::NAN)],
            &what,
        );
    }
}

#[test]
fn a_bag_imports_to_its_ground_truth_and_learns_and_adapts_like_it() {
    let Some(bags) = Bags::new() else { return };
    let (truth, truth_scene) = bags.truth();
    let (csv, scene) = (bags.path("demo.csv"), bags.path("scene.json"));
    let said = bags.import(&args![
        "--tool-frame",
        "tool",
        "-o",
        &csv,
        "--scene",
        &scene
    ]);
    // Every repeat and every swapped pair of write_bag.py was noticed.
    assert!(said.contains("transforms out of order"), "{said}");

    let imported = read_demo(&csv).expect("the imported CSV reads as a demonstration");
    assert_eq!(imported.rows.len(), truth.rows.len());
    assert_rows_equal(&imported, &truth, 0);
    let imported_scene = read_scene(&scene).expect("the imported scene reads");
    let first = &truth.rows[0];
    let start = PoseF64 {
        position: first.position,
        orientation_wxyz: first.orientation_wxyz,
    };
    close_pose(
        imported_scene.start.as_ref().expect("a start"),
        &start,
        "start",
    );
    assert_eq!(imported_scene.objects.len(), truth_scene.objects.len());
    for (a, b) in imported_scene.objects.iter().zip(&truth_scene.objects) {
        assert_eq!((&a.name, &a.kind, a.radius), (&b.name, &b.kind, b.radius));
        close_pose(&a.pose, &b.pose, &a.name);
    }

    // The same bag with lz4 chunks instead of zstd gives the same files.
    let (lz4_csv, lz4_scene) = (bags.path("lz4.csv"), bags.path("lz4.json"));
    bags.import_from(
        "lz4.mcap",
        &args![
            "--tool-frame",
            "tool",
            "-o",
            &lz4_csv,
            "--scene",
            &lz4_scene
        ],
    );
    let read = |p: &Path| fs::read_to_string(p).expect("read");
    assert_eq!(read(&lz4_csv), read(&csv));
    assert_eq!(read(&lz4_scene), read(&scene));

    // The same tool pose from the PoseStamped topic (in `world`, chained to `base`).
    let from_topic = bags.path("topic.csv");
    bags.import(&args!["--pose-topic", "/tool_pose", "-o", &from_topic]);
    assert_rows_equal(&read_demo(&from_topic).expect("CSV"), &truth, 0);

    // Learned and adapted, the import reproduces what the ground truth does.
    let adapt = |demo: &Path, scene: &Path, name: &str| {
        let program = bags.path(&format!("{name}.teach"));
        ok(&args!["learn", demo, "--scene", scene, "-o", &program]);
        let out = bags.path(&format!("{name}-adapted.csv"));
        let new_scene = bags.path("truth/scene-cube-turned.json");
        ok(&args![
            "adapt", &program, "--scene", new_scene, "-o", &out, "--rate", "50"
        ]);
        read_demo(&out).expect("adapted CSV")
    };
    // The ground truth's learning with the start the import gives (the first sample).
    let truth_scene_file = bags.path("truth-scene.json");
    let mut with_start = truth_scene.clone();
    with_start.start = Some(start);
    fs::write(
        &truth_scene_file,
        teachonce::format::scene::format_scene(&with_start),
    )
    .expect("write");
    let from_truth = adapt(&bags.path("truth/demo.csv"), &truth_scene_file, "truth");
    let from_bag = adapt(&csv, &scene, "bag");
    assert_eq!(from_bag.rows.len(), from_truth.rows.len());
    assert_rows_equal(&from_bag, &from_truth, 0);
}

#[test]
fn a_time_range_and_a_scene_from_any_instant() {
    let Some(bags) = Bags::new() else { return };
    let (truth, truth_scene) = bags.truth();
    // Samples 100 to 300 of the truth (0.01 s apart), the times from the first.
    let (from, to) = (truth.rows[100].t, truth.rows[300].t);
    let csv = bags.path("range.csv");
    bags.import(&args![
        "--tool-frame",
        "tool",
        "--from",
        format!("{from}"),
        "--to",
        format!("{to}"),
        "-o",
        &csv
    ]);
    let imported = read_demo(&csv).expect("CSV");
    assert_eq!(imported.rows.len(), 201);
    assert_rows_equal(&imported, &truth, 100);

    // The scene 2 s into that range: the tool's pose then, the objects slid by 0.1 m/s.
    let k = 300;
    let at = truth.rows[k].t - from;
    let scene = bags.path("at.json");
    bags.import(&args![
        "--tool-frame",
        "tool",
        "--from",
        format!("{from}"),
        "--scene",
        &scene,
        "--scene-at",
        format!("{at}")
    ]);
    let s = read_scene(&scene).expect("scene");
    let row = &truth.rows[k];
    close_pose(
        s.start.as_ref().expect("start"),
        &PoseF64 {
            position: row.position,
            orientation_wxyz: row.orientation_wxyz,
        },
        "start at",
    );
    for (a, b) in s.objects.iter().zip(&truth_scene.objects) {
        let mut slid = b.pose.clone();
        slid.position[0] += SLIDE * row.t;
        close_pose(&a.pose, &slid, &a.name);
    }
}

#[test]
fn refusals_are_one_line_and_write_nothing() {
    let Some(bags) = Bags::new() else { return };
    let bag = bags.path("bag.mcap");
    let out = bags.path("never.csv");
    let cases: Vec<(Vec<OsString>, &[&str])> = vec![
        (
            args!["--base-frame", "base", "--tool-frame", "gripper"],
            &["frame `gripper` is not in the tf tree", "frames present: base, cube_link, flange"],
        ),
        (
            args!["--base-frame", "base", "--tool-frame", "tool", "--object", "m=marker"],
            &["broken tf chain", "`marker` (tree root `table_root`)"],
        ),
        (
            args!["--base-frame", "base", "--tool-frame", "tool", "--gripper-joint", "j", "--joint-topic", "/js"],
            &["no topic /js (needed for --gripper-joint)", "/joint_states (sensor_msgs/msg/JointState"],
        ),
        (
            args!["--base-frame", "base", "--tool-frame", "tool", "--gripper-joint", "finger"],
            &["no joint `finger`", "joints present: arm_joint, finger_joint"],
        ),
        (
            args!["--pose-topic", "/joint_states"],
            &["topic /joint_states has type sensor_msgs/msg/JointState, not geometry_msgs/msg/PoseStamped"],
        ),
        (
            args!["--base-frame", "base", "--tool-frame", "tool", "--from", "100"],
            &["no tool sample in the time range"],
        ),
        (
            args!["--base-frame", "base", "--tool-frame", "tool", "--scene", bags.path("s.json"), "--scene-at", "99"],
            &["the transform base -> flange is known from"],
        ),
        (
            args!["--base-frame", "table_root", "--tool-frame", "marker"],
            &["static only"],
        ),
    ];
    let check = |a: Vec<OsString>, bag: &Path, expected: &[&str]| {
        let mut all = args!["import", bag, "-o", &out];
        all.extend(a);
        let (success, _, stderr) = teachonce(&all);
        assert!(!success, "{all:?}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(stderr.contains("fix: "), "{stderr}");
        for e in expected {
            assert!(stderr.contains(e), "{e}: {stderr}");
        }
        assert!(!out.exists() && !bags.path("s.json").exists(), "{all:?}");
    };
    for (a, expected) in cases {
        check(a, &bag, expected);
    }
    check(
        args!["--base-frame", "base", "--tool-frame", "tool"],
        &bags.path("json-tf.mcap"),
        &["topic /tf has message encoding `json`, which is not supported"],
    );
    check(
        args!["--base-frame", "base", "--tool-frame", "tool"],
        &bags.path("truth/demo.csv"),
        &["not a readable MCAP file"],
    );
}

/// The outer records of an MCAP file: each one's offset of its `u64` length field
/// and that length (after the 8-byte magic: opcode, length, body).
fn record_lengths(bytes: &[u8]) -> Vec<(usize, u64)> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().expect("8 bytes"));
        out.push((at + 1, len));
        match usize::try_from(len)
            .ok()
            .and_then(|l| (at + 9).checked_add(l))
        {
            Some(next) if next <= bytes.len() => at = next,
            _ => break,
        }
    }
    out
}

/// `teachonce import BAG` under a 512 MiB address-space limit: the exit code (or
/// `None` when a signal ended it) and stderr.
fn import_limited(bag: &Path, out: &Path) -> (Option<i32>, String) {
    let run = Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 524288 && exec \"$0\" \"$@\"")
        .arg(teachonce_bin())
        .args([
            "import",
            &bag.display().to_string(),
            "--base-frame",
            "base",
            "--tool-frame",
            "tool",
        ])
        .arg("-o")
        .arg(out)
        .output()
        .expect("cannot start sh");
    (
        run.status.code(),
        String::from_utf8_lossy(&run.stderr).into_owned(),
    )
}

/// Corrupted bags (issue 18: 140 record lengths changed, 150 random byte changes,
/// compressed and uncompressed chunks) and a CDR message that claims a 4 GiB string:
/// every one either imports or exits 1 with a one-line error, under a 512 MiB
/// address-space limit; none panics or aborts.
#[test]
fn corrupted_bags_are_one_line_errors_within_a_memory_limit() {
    let Some(bags) = Bags::new() else { return };
    let dir = bags.path("corrupt");
    fs::create_dir_all(&dir).expect("dir");
    let out = dir.join("out.csv");
    let mut corpus: Vec<(String, Vec<u8>)> = Vec::new();
    for source in ["bag.mcap", "plain.mcap"] {
        let bytes = fs::read(bags.path(source)).expect("bag");
        let records = record_lengths(&bytes);
        assert!(records.len() >= 10, "{source}: {} records", records.len());
        for (k, &(at, len)) in records.iter().enumerate().take(10) {
            for bad in [
                0,
                len.saturating_sub(1),
                len + 1,
                len + 4096,
                1 << 40,
                0x00FF_FFFF_FFFF_FFFA,
                u64::MAX,
            ] {
                let mut b = bytes.clone();
                b[at..at + 8].copy_from_slice(&bad.to_le_bytes());
                corpus.push((format!("{source} record {k} length {bad}"), b));
            }
        }
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for case in 0..75 {
            let mut b = bytes.clone();
            let changes = 1 + next() % 8;
            for _ in 0..changes {
                let at = (next() as usize) % b.len();
                b[at] = next() as u8;
            }
            corpus.push((format!("{source} random change {case}"), b));
        }
    }
    assert_eq!(corpus.len(), 140 + 150);
    let mut refused = 0;
    for (what, bytes) in &corpus {
        let bag = dir.join("case.mcap");
        fs::write(&bag, bytes).expect("write");
        let _ = fs::remove_file(&out);
        let (code, stderr) = import_limited(&bag, &out);
        assert!(!stderr.contains("panicked"), "{what}: {stderr}");
        match code {
            Some(0) => {}
            Some(1) => {
                refused += 1;
                assert_eq!(stderr.lines().count(), 1, "{what}: {stderr}");
                assert!(stderr.starts_with("teachonce: error: "), "{what}: {stderr}");
                assert!(!out.exists(), "{what}: an output after an error");
            }
            other => panic!("{what}: exit {other:?}: {stderr}"),
        }
    }
    println!(
        "{refused} of {} corrupted bags refused, the others imported",
        corpus.len()
    );
    // Most are refused (a changed length throws the records after it out of step).
    assert!(refused >= corpus.len() / 2, "{refused}");
    let (code, stderr) = import_limited(&bags.path("cdr-bomb.mcap"), &out);
    assert_eq!(code, Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("a string at byte 16 claims 4294967280 bytes"),
        "{stderr}"
    );
}
