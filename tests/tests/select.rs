//! End-to-end tests of behaviors in the `teachonce` binary: `select` ranks programs
//! made with `synth` (T3 pen, T4 place, T5 stir) over a table of scenes and explains
//! every refusal; scenes with objects of other kinds are matched (ignored with a
//! note, refused under `--strict-objects`); `inspect` shows the resources and the
//! machine, also of version 1 files and of notes written before behaviors.

use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::{json, Value};
use teachonce::format::program_file::{
    load_program, read_program_bytes, write_program_bytes, MAGIC,
};
use teachonce_core::checksum::crc32;
use teachonce_tests::binary::teachonce_bin;

struct Run {
    ok: bool,
    stdout: String,
    stderr: String,
}

fn teachonce(args: &[OsString]) -> Run {
    let out = Command::new(teachonce_bin())
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("cannot start teachonce");
    let run = Run {
        ok: out.status.success(),
        stdout: String::from_utf8(out.stdout).expect("UTF-8"),
        stderr: String::from_utf8(out.stderr).expect("UTF-8"),
    };
    assert!(!run.stderr.contains("panicked"), "{}", run.stderr);
    run
}

macro_rules! args {
    ($($a:expr),* $(,)?) => {
        Vec::<OsString>::from([$(OsString::from($a)),*])
    };
}

fn ok(args: &[OsString]) -> Run {
    let run = teachonce(args);
    assert!(
        run.ok,
        "{args:?}\nstdout:\n{}\nstderr:\n{}",
        run.stdout, run.stderr
    );
    run
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).expect("read")).expect("JSON")
}

/// The synthesised T3..T5 files, three programs learned from their first
/// demonstrations (`place` requires its destination by name) and their scenes'
/// objects by name.
struct Fixture {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    /// stir (T5), place (T4), draw (T3), in the order given to `select`.
    programs: [PathBuf; 3],
    objects: Vec<Value>,
    start: Value,
}

impl Fixture {
    fn new() -> Self {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().to_path_buf();
        ok(&args!["synth", "--series", "T3,T4,T5", "-o", &root]);
        let learn = |task: &str, name: &str, extra: &[&str]| {
            let out = root.join(format!("{name}.teach"));
            let mut a = args![
                "learn",
                root.join(task).join(format!("{task}_d01.csv")),
                "--scene",
                root.join(task).join(format!("{task}_d01.scene.json")),
                "-o",
                &out
            ];
            a.extend(extra.iter().map(OsString::from));
            ok(&a);
            out
        };
        let programs = [
            learn("T5", "stir", &[]),
            learn("T4", "place", &["--require-name", "destination"]),
            learn("T3", "draw", &[]),
        ];
        let mut objects = Vec::new();
        let mut start = Value::Null;
        for task in ["T5", "T4", "T3"] {
            let scene = read_json(&root.join(task).join(format!("{task}_d01.scene.json")));
            start = scene["start"].clone();
            objects.extend(
                scene["objects"]
                    .as_array()
                    .expect("objects")
                    .iter()
                    .cloned(),
            );
        }
        Fixture {
            _tmp: tmp,
            root,
            programs,
            objects,
            start,
        }
    }

    /// The demonstrated object named `name`, renamed to `as_name`, moved by `shift`.
    fn object(&self, name: &str, as_name: &str, shift: [f64; 3]) -> Value {
        let mut o = self
            .objects
            .iter()
            .find(|o| o["name"] == name)
            .unwrap_or_else(|| panic!("no object `{name}`"))
            .clone();
        o["name"] = json!(as_name);
        for (axis, d) in shift.iter().enumerate() {
            let p = o["position"][axis].as_f64().expect("position");
            o["position"][axis] = json!(p + d);
        }
        o
    }

    fn scene(&self, file: &str, objects: Vec<Value>) -> PathBuf {
        let path = self.root.join(file);
        let text = json!({"start": self.start, "objects": objects});
        fs::write(&path, serde_json::to_string_pretty(&text).expect("JSON")).expect("write");
        path
    }

    fn inspect_json(&self, program: &Path) -> Value {
        let run = ok(&args!["inspect", program, "--json"]);
        serde_json::from_str(&run.stdout).expect("inspect --json")
    }
}

/// The first state of `behavior` (inspect --json) whose condition names `object`.
fn first_state_needing(behavior: &Value, object: &str) -> u64 {
    behavior["states"]
        .as_array()
        .expect("states")
        .iter()
        .find(|s| {
            s["condition"]
                .as_array()
                .is_some_and(|c| c.contains(&json!(object)))
        })
        .and_then(|s| s["index"].as_u64())
        .unwrap_or_else(|| panic!("no state needs `{object}`"))
}

/// What one program should make of a scene.
#[derive(Clone, Copy, Debug)]
enum Expect {
    Ready,
    /// Starts, then waits for this object.
    Partial(&'static str),
    /// Cannot start: waits for this object.
    Blocked(&'static str),
}

#[test]
fn select_ranks_the_programs_over_a_table_of_scenes_and_explains_every_refusal() {
    use Expect::{Blocked, Partial, Ready};
    let fx = Fixture::new();
    let behaviors: Vec<Value> = fx
        .programs
        .iter()
        .map(|p| fx.inspect_json(p)["behavior"].clone())
        .collect();
    let names = ["stir", "place", "draw"];
    let o = |name: &str| fx.object(name, name, [0.0; 3]);
    let far = [0.6, 0.6, 0.0];
    let cup = json!({"name": "cup", "kind": "cup", "position": [0.3, 0.3, 0.02],
        "orientation_wxyz": [1.0, 0.0, 0.0, 0.0], "radius": 0.04});
    // (scene, objects, expected verdict of stir, place, draw, expected top pick).
    let table: Vec<(&str, Vec<Value>, [Expect; 3], &str)> = vec![
        (
            "empty",
            vec![],
            [Blocked("spoon"), Blocked("object"), Blocked("pen")],
            "stir",
        ),
        (
            "spoon",
            vec![o("spoon")],
            [Partial("bowl"), Blocked("object"), Blocked("pen")],
            "stir",
        ),
        (
            "bowl",
            vec![o("bowl")],
            [Blocked("spoon"), Blocked("object"), Blocked("pen")],
            "stir",
        ),
        (
            "stir",
            vec![o("spoon"), o("bowl")],
            [Ready, Blocked("object"), Blocked("pen")],
            "stir",
        ),
        (
            "place",
            vec![o("object"), o("destination")],
            [Blocked("spoon"), Ready, Blocked("pen")],
            "place",
        ),
        (
            "object",
            vec![o("object")],
            [Blocked("spoon"), Partial("destination"), Blocked("pen")],
            "place",
        ),
        (
            "draw",
            vec![o("pen"), o("target")],
            [Blocked("spoon"), Blocked("object"), Ready],
            "draw",
        ),
        (
            "pen",
            vec![o("pen")],
            [Blocked("spoon"), Blocked("object"), Partial("target")],
            "draw",
        ),
        (
            "no-bowl",
            vec![o("spoon"), o("object"), o("destination")],
            [Partial("bowl"), Ready, Blocked("pen")],
            "place",
        ),
        (
            "stir-and-a-cup",
            vec![cup.clone(), o("spoon"), o("bowl")],
            [Ready, Blocked("object"), Blocked("pen")],
            "stir",
        ),
        (
            // The destination is required by name: a `tray` of its kind will not do.
            "tray",
            vec![
                o("object"),
                fx.object("destination", "tray", [0.0; 3]),
                o("pen"),
            ],
            [Blocked("spoon"), Partial("destination"), Partial("target")],
            "place",
        ),
        (
            // Two spoons, neither named `spoon`: the one keeping the distances.
            "two-spoons",
            vec![
                fx.object("spoon", "spoon_far", far),
                fx.object("spoon", "spoon_near", [0.0; 3]),
                o("bowl"),
            ],
            [Ready, Blocked("object"), Blocked("pen")],
            "stir",
        ),
    ];
    assert!(table.len() >= 10);
    for (file, objects, expected, top) in table {
        let scene = fx.scene(&format!("{file}.json"), objects);
        let mut a = args!["select", "--scene", &scene, "--json"];
        a.extend(fx.programs.iter().map(OsString::from));
        let run = ok(&a);
        let out: Value = serde_json::from_str(&run.stdout).expect("select --json");
        let ranking = out["ranking"].as_array().expect("ranking");
        assert_eq!(ranking.len(), 3, "{file}");
        assert_eq!(ranking[0]["name"], top, "{file}: top pick\n{}", run.stdout);
        // Standings never improve down the ranking.
        let order = |s: &Value| ["ready", "partial", "blocked"].iter().position(|x| s == x);
        let standings: Vec<_> = ranking.iter().map(|v| order(&v["standing"])).collect();
        assert!(
            standings.windows(2).all(|w| w[0] <= w[1]),
            "{file}: {standings:?}"
        );
        for ((name, expect), behavior) in names.iter().zip(expected).zip(&behaviors) {
            let v = ranking
                .iter()
                .find(|v| v["name"] == *name)
                .unwrap_or_else(|| panic!("{file}: `{name}` not ranked"));
            let ctx = format!("{file}: {name}: {v}");
            match expect {
                Ready => {
                    assert_eq!(v["standing"], "ready", "{ctx}");
                    assert_eq!(v["reason"], Value::Null, "{ctx}");
                }
                Partial(missing) | Blocked(missing) => {
                    let standing = if matches!(expect, Partial(_)) {
                        "partial"
                    } else {
                        "blocked"
                    };
                    assert_eq!(v["standing"], standing, "{ctx}");
                    assert_eq!(v["reason"], format!("waiting for `{missing}`"), "{ctx}");
                    assert_eq!(
                        v["blocked_state"],
                        first_state_needing(behavior, missing),
                        "{ctx}"
                    );
                }
            }
        }
        // The text output says the same, one line per program in rank order.
        let mut a = args!["select", "--scene", &scene];
        a.extend(fx.programs.iter().map(OsString::from));
        let text = ok(&a).stdout;
        for (i, v) in ranking.iter().enumerate() {
            let reason = v["reason"].as_str().map_or(String::new(), |r| {
                format!(": cannot enter s_{}: {r}", v["blocked_state"])
            });
            let line = format!(
                "{:>3}. {}: {}{reason}",
                i + 1,
                v["program"].as_str().expect("program"),
                v["standing"].as_str().expect("standing")
            );
            assert!(
                text.lines().any(|l| l == line),
                "{file}: no line `{line}` in\n{text}"
            );
        }
        // Matching: the cup is noted as ignored; the near spoon kept the distances.
        if file == "stir-and-a-cup" {
            assert!(
                run.stderr.lines().any(|l| l.starts_with("teachonce: note: ")
                    && l.ends_with("object `cup` (kind `cup`) is not used by any of the programs (ignored)")),
                "{}",
                run.stderr
            );
        }
        if file == "two-spoons" {
            let stir = ranking.iter().find(|v| v["name"] == "stir").expect("stir");
            let spoon = &stir["choices"][0];
            assert_eq!(spoon["object"], "spoon_near", "{stir}");
            assert_eq!(
                spoon["rule"],
                "by the demonstrated distances between the frames"
            );
            assert_eq!(spoon["candidates"], 2);
        }
    }
}

#[test]
fn two_demonstrations_of_the_same_task_are_contradictory() {
    let fx = Fixture::new();
    let second = fx.root.join("place2.teach");
    let t4 = fx.root.join("T4");
    ok(&args![
        "learn",
        t4.join("T4_d02.csv"),
        "--scene",
        t4.join("T4_d02.scene.json"),
        "-o",
        &second,
        "--require-name",
        "destination"
    ]);
    let scene = fx.scene("all.json", fx.objects.clone());
    let run = ok(&args![
        "select",
        "--scene",
        &scene,
        &fx.programs[0],
        &fx.programs[1],
        &second
    ]);
    let warnings: Vec<&str> = run
        .stderr
        .lines()
        .filter(|l| l.contains("contradictory demonstrations"))
        .collect();
    assert_eq!(warnings.len(), 1, "{}", run.stderr);
    assert!(
        warnings[0].contains(&format!(
            "{} and {}",
            fx.programs[1].display(),
            second.display()
        )) && warnings[0]
            .ends_with("the same conditions and resources; a scene cannot tell them apart"),
        "{}",
        warnings[0]
    );
}

#[test]
fn objects_of_other_kinds_are_ignored_with_a_note_and_refused_when_strict() {
    let fx = Fixture::new();
    let place = &fx.programs[1];
    let moved = |name: &str| fx.object(name, name, [0.03, -0.02, 0.0]);
    let plain = fx.scene("plain.json", vec![moved("object"), moved("destination")]);
    let crowded = fx.scene(
        "crowded.json",
        vec![
            moved("spoon"),
            moved("object"),
            moved("bowl"),
            moved("destination"),
        ],
    );
    let out = fx.root.join("out");
    fs::create_dir_all(&out).expect("dir");
    let (a, b) = (out.join("plain.csv"), out.join("crowded.csv"));
    let run = ok(&args!["adapt", place, "--scene", &plain, "-o", &a]);
    assert_eq!(run.stderr, "");
    let run = ok(&args!["adapt", place, "--scene", &crowded, "-o", &b]);
    let notes: Vec<&str> = run.stderr.lines().collect();
    let want = |name: &str| {
        format!(
            "teachonce: note: {}: object `{name}` (kind `{name}`) is not used by the program (ignored)",
            crowded.display()
        )
    };
    assert_eq!(notes, [want("spoon"), want("bowl")], "{}", run.stderr);
    // The ignored objects change nothing.
    assert_eq!(fs::read(&a).expect("a"), fs::read(&b).expect("b"));
    // inspect and plot adapt through the same matching.
    let run = ok(&args!["inspect", place, "--scene", &crowded]);
    assert_eq!(run.stderr.lines().count(), 2, "{}", run.stderr);
    let svg = out.join("plot.svg");
    let run = ok(&args!["plot", place, "--scene", &crowded, "-o", &svg]);
    assert_eq!(run.stderr.lines().count(), 2, "{}", run.stderr);

    // Strict: the old one-line refusal naming the object, nothing written.
    let c = out.join("strict.csv");
    for cmd in ["adapt", "plot"] {
        let run = teachonce(&args![
            cmd,
            place,
            "--scene",
            &crowded,
            "-o",
            &c,
            "--strict-objects"
        ]);
        assert!(!run.ok && !c.exists(), "{cmd}: {}", run.stderr);
        assert_eq!(run.stderr.lines().count(), 1, "{cmd}: {}", run.stderr);
        assert!(
            run.stderr.starts_with("teachonce: error: ")
                && run
                    .stderr
                    .contains("objects[0].kind: `spoon` is not a kind this program uses"),
            "{cmd}: {}",
            run.stderr
        );
    }

    // Among several objects of a kind, the choice is reported and the one keeping
    // the demonstrated distances is taken (bit for bit the same as alone).
    let two = fx.scene(
        "two-objects.json",
        vec![
            fx.object("object", "box_far", [0.0, 0.5, 0.0]),
            fx.object("object", "box", [0.03, -0.02, 0.0]),
            moved("destination"),
        ],
    );
    let t = out.join("two.csv");
    let run = ok(&args!["adapt", place, "--scene", &two, "-o", &t]);
    assert_eq!(
        run.stderr.trim_end(),
        format!(
            "teachonce: note: {}: f_1 `object` takes object `box` of 2 candidates of kind `object` (by the demonstrated distances between the frames)",
            two.display()
        )
    );
    assert_eq!(fs::read(&a).expect("a"), fs::read(&t).expect("two"));

    // A required name: `place` refuses a destination named otherwise.
    let tray = fx.scene(
        "tray.json",
        vec![moved("object"), fx.object("destination", "tray", [0.0; 3])],
    );
    let run = teachonce(&args!["adapt", place, "--scene", &tray, "-o", &c]);
    assert!(!run.ok && !c.exists(), "{}", run.stderr);
    assert_eq!(run.stderr.lines().count(), 1, "{}", run.stderr);
    assert!(
        run.stderr.contains("no object named `destination`") && run.stderr.contains("only: tray"),
        "{}",
        run.stderr
    );
    // An unknown --require-name is refused at learning, naming the known objects.
    let t4 = fx.root.join("T4");
    let run = teachonce(&args![
        "learn",
        t4.join("T4_d01.csv"),
        "--scene",
        t4.join("T4_d01.scene.json"),
        "-o",
        out.join("x.teach"),
        "--require-name",
        "plate"
    ]);
    assert!(!run.ok && !out.join("x.teach").exists());
    assert_eq!(run.stderr.lines().count(), 1, "{}", run.stderr);
    assert!(
        run.stderr.contains("--require-name plate") && run.stderr.contains("object, destination"),
        "{}",
        run.stderr
    );
}

/// A version 1 file of the same program (no notes).
fn version_1(program: &[u8]) -> Vec<u8> {
    let mut b = MAGIC.to_vec();
    b.extend_from_slice(&1u16.to_le_bytes());
    b.extend_from_slice(&0u16.to_le_bytes());
    b.extend_from_slice(&u32::try_from(program.len()).expect("len").to_le_bytes());
    b.extend_from_slice(program);
    let crc = crc32(&b);
    b.extend_from_slice(&crc.to_le_bytes());
    b
}

#[test]
fn inspect_shows_the_machine_also_of_older_files() {
    let fx = Fixture::new();
    let [stir, place, _] = &fx.programs;
    let j = fx.inspect_json(stir);
    let b = &j["behavior"];
    assert_eq!(b["resources_stored"], true);
    assert_eq!(b["gripper"], true);
    // One state per segment; object segments need their object, transfers both.
    let segments = j["segments"].as_array().expect("segments");
    let states = b["states"].as_array().expect("states");
    assert_eq!(states.len(), segments.len());
    let label = |f: u64| match f {
        0 => Value::Null,
        f => b["objects"][usize::try_from(f - 1).expect("frame")]["name"].clone(),
    };
    for (s, seg) in states.iter().zip(segments) {
        let mut want: Vec<Value> = [&seg["from_frame"], &seg["to_frame"]]
            .iter()
            .filter_map(|f| f.as_u64())
            .filter(|f| *f > 0)
            .map(label)
            .collect();
        want.dedup();
        assert_eq!(s["condition"].as_array().expect("condition"), &want, "{s}");
        assert_eq!(s["action"]["first_sample"], seg["first_sample"]);
        assert_eq!(s["action"]["last_sample"], seg["last_sample"]);
    }
    // The spoon is held from its grasp to its release, and the bowl never.
    let holds = b["holds"].as_array().expect("holds");
    assert_eq!(holds.len(), 1, "{holds:?}");
    assert_eq!(holds[0]["object"], "spoon");
    // The text shows each state with its condition and the hold.
    let text = ok(&args!["inspect", stir]).stdout;
    assert!(
        text.contains(
            "behavior `stir`: arm, gripper, f_1 spoon `spoon` (any), f_2 bowl `bowl` (any)"
        ),
        "{text}"
    );
    for (k, s) in states.iter().enumerate() {
        let c: Vec<&str> = s["condition"]
            .as_array()
            .expect("condition")
            .iter()
            .filter_map(Value::as_str)
            .collect();
        let c = if c.is_empty() {
            "ε".to_string()
        } else {
            c.join(", ")
        };
        let line = format!(
            "  s_{k}: c = {{{c}}}  a = samples {}..={} ",
            s["action"]["first_sample"], s["action"]["last_sample"]
        );
        assert!(
            text.lines().any(|l| l.starts_with(&line)),
            "no `{line}` in\n{text}"
        );
    }
    let grasp = holds[0]["grasp_state"].as_u64().expect("grasp");
    assert!(
        text.contains(&format!("  s_{grasp}: "))
            && text.contains("grasps spoon")
            && text.contains("releases spoon")
    );

    // A version 1 file (a postcard program) and a file whose notes predate
    // behaviors: the same machine, resources extracted from the program, no name
    // required.
    let (_, program, _) = read_program_bytes(place).expect("read");
    let postcard_program =
        postcard::to_stdvec(&*load_program(place).expect("load")).expect("postcard");
    let stored = fx.inspect_json(place)["behavior"].clone();
    assert_eq!(stored["objects"][1]["name_required"], true);
    let v1 = fx.root.join("place-v1.teach");
    fs::write(&v1, version_1(&postcard_program)).expect("write");
    let old_v2 = fx.root.join("place-old-notes.teach");
    let old_notes =
        postcard::to_stdvec(&Option::<teachonce_core::ConditionReport>::None).expect("notes");
    write_program_bytes(&old_v2, &program, &old_notes).expect("write");
    for old in [&v1, &old_v2] {
        let b = fx.inspect_json(old)["behavior"].clone();
        assert_eq!(b["resources_stored"], false, "{}", old.display());
        assert_eq!(b["states"], stored["states"]);
        assert_eq!(b["holds"], stored["holds"]);
        let mut objects = stored["objects"].clone();
        objects[1]["name_required"] = json!(false);
        assert_eq!(b["objects"], objects);
        let text = ok(&args!["inspect", old]).stdout;
        assert!(
            text.contains("resources extracted from the program"),
            "{text}"
        );
    }
}
