//! End to end, two processes: `teachonce-firmware-sim` on a real pseudo-terminal (and
//! on its simulated CAN bus), `teachonce push` a program learnt from `teachonce demo`'s
//! files, `teachonce run` it with a new scene: the recorded setpoints equal
//! `teachonce adapt --rate 100` with the simulator's limits (both time-scale within
//! them). The sim runs in its deterministic fast mode. The RAIL demonstrations, when
//! present, run in their own and another demonstration's scene.
//!
//! The `teachonce` binary is looked up next to the simulator's (both are built by
//! `cargo test --workspace`).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

struct Sim {
    child: Child,
    first_line: String,
}

impl Sim {
    fn start(args: &[&str]) -> Sim {
        let mut child = Command::new(env!("CARGO_BIN_EXE_teachonce-firmware-sim"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start the simulator");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        Sim {
            child,
            first_line: line.trim().to_string(),
        }
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn teachonce() -> PathBuf {
    let sim = PathBuf::from(env!("CARGO_BIN_EXE_teachonce-firmware-sim"));
    let bin = sim.parent().unwrap().join("teachonce");
    assert!(
        bin.exists(),
        "{} is missing: build it with `cargo build -p teachonce` (cargo test --workspace does)",
        bin.display()
    );
    bin
}

fn cli(args: &[&str]) -> Output {
    Command::new(teachonce()).args(args).output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = cli(args);
    assert!(
        out.status.success(),
        "teachonce {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The CSV's header and rows.
fn csv_table(path: &Path) -> (String, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    (header, rows)
}

/// The same columns and rows, at f32 precision.
fn assert_same_setpoints(run: &Path, adapt: &Path, what: &str) {
    let ((run_header, a), (header, b)) = (csv_table(run), csv_table(adapt));
    assert_eq!(run_header, header, "{what}");
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(&b) {
        for (u, v) in x.iter().zip(y) {
            assert!(
                (u - v).abs() <= 1e-6 * v.abs().max(1.0),
                "{what}: {x:?} vs {y:?}"
            );
        }
    }
}

fn demo(dir: &Path) -> (String, String) {
    ok(&["demo", "--out", dir.to_str().unwrap()]);
    (
        dir.join("pick-place.teach").display().to_string(),
        dir.join("scene-cube-turned.json").display().to_string(),
    )
}

#[test]
fn push_and_run_over_a_pty_equal_adapt() {
    let dir = tempfile::tempdir().unwrap();
    let (program, scene) = demo(dir.path());
    let flash = dir.path().join("flash.img");
    let sim = Sim::start(&["--pty", "--fast", "--flash", flash.to_str().unwrap()]);
    let port = sim.first_line.clone();
    assert!(port.starts_with("/dev/"), "{port}");
    let out = ok(&["push", &program, "--port", &port, "--slot", "1"]);
    assert!(
        out.starts_with("pushed ") && out.contains(" bytes in ") && out.contains("0 retries"),
        "{out}"
    );
    let run = dir.path().join("run.csv");
    let out = ok(&[
        "run",
        "--port",
        &port,
        "--slot",
        "1",
        "--scene",
        &scene,
        "-o",
        run.to_str().unwrap(),
    ]);
    assert!(out.contains("rows at 100 Hz"), "{out}");
    let adapted = dir.path().join("adapt.csv");
    ok(&[
        "adapt",
        &program,
        "--scene",
        &scene,
        "-o",
        adapted.to_str().unwrap(),
        "--rate",
        "100",
        // The simulator's default limits (the device scales within them).
        "--max-speed",
        "1.5",
        "--max-acceleration",
        "50",
    ]);
    assert_same_setpoints(&run, &adapted, "pick-place");
    drop(sim);
    // The flash image keeps the program across a restart of the simulator.
    let sim = Sim::start(&["--pty", "--fast", "--flash", flash.to_str().unwrap()]);
    let again = dir.path().join("again.csv");
    ok(&[
        "run",
        "--port",
        &sim.first_line,
        "--slot",
        "1",
        "--scene",
        &scene,
        "-o",
        again.to_str().unwrap(),
    ]);
    assert_same_setpoints(&again, &adapted, "pick-place after a restart");
    // An empty slot is refused in one line.
    let out = cli(&[
        "run",
        "--port",
        &sim.first_line,
        "--slot",
        "2",
        "--scene",
        &scene,
        "-o",
        again.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("slot 2 holds no program; fix:")
            && err.lines().count() == 1,
        "{err}"
    );
}

/// Issue 10's faults on the pty (20 % of the frames lost, 1 % of the bytes
/// corrupted, 5 % doubled, both ways), default link options: `push` completes,
/// the scene and the start get through, and `run` either writes every row (equal
/// to `adapt`) or fails naming how many are missing; it never exits 0 with rows
/// missing.
#[test]
fn push_and_run_under_loss_give_every_row_or_fail_loudly() {
    let dir = tempfile::tempdir().unwrap();
    let (program, scene) = demo(dir.path());
    let flash = dir.path().join("flash.img");
    let adapted = dir.path().join("adapt.csv");
    ok(&[
        "adapt",
        &program,
        "--scene",
        &scene,
        "-o",
        adapted.to_str().unwrap(),
        "--rate",
        "100",
        "--max-speed",
        "1.5",
        "--max-acceleration",
        "50",
    ]);
    let (mut complete, mut loud) = (0, 0);
    for seed in ["1", "2", "3"] {
        let sim = Sim::start(&[
            "--pty",
            "--fast",
            "--flash",
            flash.to_str().unwrap(),
            "--drop",
            "0.2",
            "--corrupt",
            "0.01",
            "--duplicate",
            "0.05",
            "--seed",
            seed,
        ]);
        let port = sim.first_line.clone();
        ok(&["push", &program, "--port", &port, "--slot", "1"]);
        let run = dir.path().join(format!("run-{seed}.csv"));
        let out = cli(&[
            "run",
            "--port",
            &port,
            "--slot",
            "1",
            "--scene",
            &scene,
            "-o",
            run.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        if out.status.success() {
            assert_same_setpoints(&run, &adapted, "every row under loss");
            complete += 1;
        } else {
            assert!(
                err.contains("telemetry rows were lost on the link") && err.lines().count() == 1,
                "{err}"
            );
            let (_, rows) = csv_table(&run);
            let (_, all) = csv_table(&adapted);
            assert!(rows.len() < all.len(), "{err}");
            loud += 1;
        }
    }
    eprintln!("under loss: {complete} runs with every row, {loud} failed naming the rows missing");
}

#[test]
fn push_and_run_over_the_simulated_can_bus_equal_adapt() {
    let dir = tempfile::tempdir().unwrap();
    let (program, scene) = demo(dir.path());
    let flash = dir.path().join("flash.img");
    let sim = Sim::start(&[
        "--can",
        "127.0.0.1:0",
        "--node",
        "5",
        "--fast",
        "--flash",
        flash.to_str().unwrap(),
    ]);
    let bus = format!("sim:{}", sim.first_line);
    let out = ok(&["push", &program, "--can", &bus, "--node", "5"]);
    assert!(out.contains("node 5"), "{out}");
    let run = dir.path().join("run.csv");
    ok(&[
        "run",
        "--can",
        &bus,
        "--node",
        "5",
        "--scene",
        &scene,
        "-o",
        run.to_str().unwrap(),
    ]);
    let adapted = dir.path().join("adapt.csv");
    ok(&[
        "adapt",
        &program,
        "--scene",
        &scene,
        "-o",
        adapted.to_str().unwrap(),
        "--rate",
        "100",
        // The simulator's default limits (the device scales within them).
        "--max-speed",
        "1.5",
        "--max-acceleration",
        "50",
    ]);
    assert_same_setpoints(&run, &adapted, "pick-place over CAN");
    // Another node id on the same bus does not answer: a one-line timeout.
    let out = cli(&[
        "push",
        &program,
        "--can",
        &bus,
        "--node",
        "6",
        "--timeout-ms",
        "100",
        "--tries",
        "2",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("no reply to hello after 2 tries")
            && err.lines().count() == 1,
        "{err}"
    );
}

/// `run --timeline` over the pty: the demo's scene at t = 0, the pad moved by 7 cm
/// at t = 1 s (while the arm is still in the start frame's segment). The device applies the second scene at the tick that reaches 1 s: the
/// rows before it are those of the run in the first scene alone, the motion changes
/// after it, never faster than the simulator's speed limit between two rows, and
/// runs again to the same rows (the device's clock, not the link's timing). A
/// timeline out of order is refused.
#[test]
fn timeline_scenes_take_effect_at_their_run_time() {
    let dir = tempfile::tempdir().unwrap();
    let (program, _) = demo(dir.path());
    let first = dir.path().join("scene.json").display().to_string();
    let flash = dir.path().join("flash.img");
    let sim = Sim::start(&["--pty", "--fast", "--flash", flash.to_str().unwrap()]);
    let port = sim.first_line.clone();
    ok(&["push", &program, "--port", &port]);
    let json = |p: &str| std::fs::read_to_string(p).unwrap();
    let pad = "\"position\": [0.45, 0.25, 0.005]";
    assert!(json(&first).contains(pad));
    let moved_pad = json(&first).replace(pad, "\"position\": [0.40, 0.30, 0.005]");
    let timeline = dir.path().join("timeline.json");
    std::fs::write(
        &timeline,
        format!(
            "[{{\"t\": 0, \"scene\": {}}}, {{\"t\": 1.0, \"scene\": {}}}]",
            json(&first),
            moved_pad
        ),
    )
    .unwrap();
    let run = |args: &[&str], out: &Path| {
        let mut all = vec!["run", "--port", &port, "-o", out.to_str().unwrap()];
        all.extend_from_slice(args);
        ok(&all)
    };
    let plain = dir.path().join("plain.csv");
    run(&["--scene", &first], &plain);
    let timed = dir.path().join("timed.csv");
    let out = run(&["--timeline", timeline.to_str().unwrap()], &timed);
    assert!(out.contains("rows at 100 Hz"), "{out}");
    let again = dir.path().join("again.csv");
    run(&["--timeline", timeline.to_str().unwrap()], &again);
    assert_same_setpoints(&again, &timed, "the same timeline twice");
    let ((_, a), (_, b)) = (csv_table(&plain), csv_table(&timed));
    // Row i is tick 10 i: rows 0..100 come before the tick of 1 s.
    for (x, y) in a.iter().zip(&b).take(100) {
        assert_eq!(x, y);
    }
    let moved = a
        .iter()
        .zip(&b)
        .skip(100)
        .any(|(x, y)| (1..4).any(|c| (x[c] - y[c]).abs() > 1e-3));
    assert!(moved, "the moved pad changed nothing");
    for w in b.windows(2) {
        let step = (1..4)
            .map(|c| (w[1][c] - w[0][c]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            step <= 1.5 * 0.01 * 1.001 + 1e-6,
            "{step} m in 10 ms: {w:?}"
        );
    }
    let bad = dir.path().join("bad.json");
    std::fs::write(
        &bad,
        format!(
            "[{{\"t\": 0, \"scene\": {0}}}, {{\"t\": 2, \"scene\": {0}}}, {{\"t\": 1, \"scene\": {0}}}]",
            json(&first)
        ),
    )
    .unwrap();
    let out = cli(&[
        "run",
        "--port",
        &port,
        "--timeline",
        bad.to_str().unwrap(),
        "-o",
        again.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("[2].t = 1: times increase: after 2 s"),
        "{err}"
    );
}

/// `push --name --priority` over the pty: the slot holds the behavior, the same
/// demonstration under a second name is reported as contradictory, a name already in
/// another slot and a name too long are refused.
#[test]
fn behaviors_pushed_over_a_pty_with_names_and_contradictions() {
    let dir = tempfile::tempdir().unwrap();
    let (program, _) = demo(dir.path());
    let flash = dir.path().join("flash.img");
    let sim = Sim::start(&["--pty", "--fast", "--flash", flash.to_str().unwrap()]);
    let port = sim.first_line.clone();
    let push = |slot: &str, name: &str| {
        cli(&[
            "push",
            &program,
            "--port",
            &port,
            "--slot",
            slot,
            "--name",
            name,
            "--priority",
            "3",
        ])
    };
    let first = push("0", "pick");
    let text = String::from_utf8_lossy(&first.stdout);
    assert!(first.status.success(), "{first:?}");
    assert!(
        text.contains("slot 0 holds behavior `pick`, priority 3"),
        "{text}"
    );
    assert!(!String::from_utf8_lossy(&first.stderr).contains("contradictory"));
    let twin = push("1", "pick-twin");
    let err = String::from_utf8_lossy(&twin.stderr);
    assert!(twin.status.success(), "{err}");
    assert!(
        err.contains("slot 1 and `pick` in slot 0 are contradictory demonstrations"),
        "{err}"
    );
    let taken = push("2", "pick");
    let err = String::from_utf8_lossy(&taken.stderr);
    assert!(!taken.status.success());
    assert!(
        err.contains("slot 0 holds a behavior of that name already; fix: choose another --name"),
        "{err}"
    );
    let long = push("2", "a-name-of-sixteen");
    let err = String::from_utf8_lossy(&long.stderr);
    assert!(
        !long.status.success() && err.contains("1 to 15 bytes"),
        "{err}"
    );
}

#[test]
fn keyed_sim_over_tcp_refuses_unsigned_uploads() {
    let dir = tempfile::tempdir().unwrap();
    let (program, _) = demo(dir.path());
    let key = dir.path().join("device.key");
    std::fs::write(&key, [0x42u8; 32]).unwrap();
    let flash = dir.path().join("flash.img");
    let sim = Sim::start(&[
        "--tcp",
        "127.0.0.1:0",
        "--fast",
        "--key",
        key.to_str().unwrap(),
        "--flash",
        flash.to_str().unwrap(),
    ]);
    let addr = sim.first_line.clone();
    let out = cli(&["push", &program, "--tcp", &addr]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("accepts signed programs only; fix: sign with the device's key: --key FILE")
            && err.lines().count() == 1,
        "{err}"
    );
    let out = ok(&[
        "push",
        &program,
        "--tcp",
        &addr,
        "--key",
        key.to_str().unwrap(),
    ]);
    assert!(out.contains(", signed"), "{out}");
    let wrong = dir.path().join("wrong.key");
    std::fs::write(&wrong, [0x43u8; 32]).unwrap();
    let out = cli(&[
        "push",
        &program,
        "--tcp",
        &addr,
        "--key",
        wrong.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("signature does not match"),
        "{err}"
    );
}

/// `--workspace` and `--gripper` take comma lists with negative numbers; the limits
/// reach the device: the demo runs inside them and is refused before motion when the
/// gripper range is narrower than its opening.
#[test]
fn limit_options_take_comma_lists_with_negative_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let (program, scene) = demo(dir.path());
    let run_with = |gripper: &str| {
        let flash = dir.path().join(format!("flash-{gripper}.img"));
        let sim = Sim::start(&[
            "--tcp",
            "127.0.0.1:0",
            "--fast",
            "--flash",
            flash.to_str().unwrap(),
            "--workspace",
            "-1,-1,0,1,1,1.5",
            "--gripper",
            gripper,
        ]);
        ok(&["push", &program, "--tcp", &sim.first_line]);
        let out = dir.path().join("run.csv");
        cli(&[
            "run",
            "--tcp",
            &sim.first_line,
            "--scene",
            &scene,
            "-o",
            out.to_str().unwrap(),
        ])
    };
    let inside = run_with("0,0.1");
    assert!(
        inside.status.success(),
        "{}",
        String::from_utf8_lossy(&inside.stderr)
    );
    let narrow = run_with("0,0.01");
    let err = String::from_utf8_lossy(&narrow.stderr);
    assert!(
        !narrow.status.success()
            && err.contains("refused before motion")
            && err.contains("gripper opening")
            && err.contains("outside [0, 0.01]"),
        "{err}"
    );
}

/// `--help` states the default limits, which are the core's `Limits::default()`;
/// a list of the wrong length or a non-number is refused naming the option.
#[test]
fn limit_options_state_their_defaults_and_refuse_bad_lists() {
    let sim = env!("CARGO_BIN_EXE_teachonce-firmware-sim");
    let help = Command::new(sim).arg("--help").output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    let l = teachonce_core::wire::Limits::default();
    let [x0, y0, z0] = l.workspace_min;
    let [x1, y1, z1] = l.workspace_max;
    for default in [
        format!("[default: {x0},{y0},{z0},{x1},{y1},{z1}]"),
        format!("[default: {}]", l.max_speed),
        format!("[default: {}]", l.max_acceleration),
        format!("[default: {},{}]", l.gripper_min, l.gripper_max),
    ] {
        assert!(help.contains(&default), "{default} missing from:\n{help}");
    }
    for (option, value, says) in [
        ("--workspace", "-1,-1,0,1,1", "5 numbers, expected 6"),
        ("--gripper", "0,x", "`x` is not a finite number"),
        ("--gripper", "0,inf", "`inf` is not a finite number"),
    ] {
        let out = Command::new(sim)
            .args(["--pty", option, value])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(option) && err.contains(says),
            "{option} {value}: {err}"
        );
    }
}

/// A key outside 16..=64 bytes is refused at start (never truncated or dropped, which
/// would leave the device unkeyed), by the simulator and by `teachonce push`.
#[test]
fn keys_of_the_wrong_length_are_refused_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let sim = env!("CARGO_BIN_EXE_teachonce-firmware-sim");
    for len in [0usize, 15, 65, 100] {
        let key = dir.path().join(format!("k{len}"));
        std::fs::write(&key, vec![7u8; len]).unwrap();
        let flash = dir.path().join("flash.img");
        let out = Command::new(sim)
            .args(["--tcp", "127.0.0.1:0", "--fast", "--key"])
            .arg(&key)
            .arg("--flash")
            .arg(&flash)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{len}-byte key accepted");
        assert!(
            err.contains(&format!(
                "the key is {len} bytes; it must be 16 to 64 bytes"
            )),
            "{len}: {err}"
        );
        let out = cli(&[
            "push",
            "nonexistent.teach",
            "--tcp",
            "127.0.0.1:9",
            "--key",
            key.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success());
        // The key is checked before anything else is read or connected.
        assert!(err.contains("it must be 16 to 64 bytes"), "{len}: {err}");
    }
}
/// The RAIL data set (`TEACHONCE_RAIL_DIR`, else `../../shared/data/rail` from this
/// crate, as tests/tests/rail.rs looks for it); `None` says SKIPPED.
fn rail_dir(test: &str) -> Option<PathBuf> {
    let dir = match std::env::var_os("TEACHONCE_RAIL_DIR") {
        Some(d) => PathBuf::from(d),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/rail"),
    };
    if dir.join("REACHING").is_dir() && dir.join("PUSHING").is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: {test}: RAIL data set {} not found (set TEACHONCE_RAIL_DIR)",
            dir.display()
        );
        None
    }
}

/// The "Done when": RAIL demonstrations of both tasks (every 10th of each,
/// 6 per task; `TEACHONCE_RAIL_STEP=1` for all), learned with the defaults and
/// pushed to the simulator with its default limits, run in their own scene and in
/// the next demonstration's; what runs equals `adapt --rate 100` with those limits.
/// Release only.
#[test]
#[cfg_attr(debug_assertions, ignore = "release test: cargo test --release")]
fn rail_demonstrations_run_on_the_simulator_equal_adapt() {
    let Some(root) = rail_dir("rail_demonstrations_run_on_the_simulator_equal_adapt") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let flash = dir.path().join("flash.img");
    let sim = Sim::start(&["--pty", "--fast", "--flash", flash.to_str().unwrap()]);
    let port = sim.first_line.clone();
    let mut runs = 0;
    for task in ["REACHING", "PUSHING"] {
        let mut csvs: Vec<PathBuf> = std::fs::read_dir(root.join(task))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "csv"))
            .collect();
        csvs.sort();
        assert!(!csvs.is_empty(), "{task}: no demonstrations");
        let step = std::env::var("TEACHONCE_RAIL_STEP")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(10);
        for i in (0..csvs.len()).step_by(step) {
            let csv = &csvs[i];
            let own = csv.with_extension("scene.json");
            let other = csvs[(i + 1) % csvs.len()].with_extension("scene.json");
            let program = dir.path().join(format!("{task}-{i}.teach"));
            ok(&[
                "learn",
                csv.to_str().unwrap(),
                "--scene",
                own.to_str().unwrap(),
                "-o",
                program.to_str().unwrap(),
            ]);
            let program = program.to_str().unwrap();
            ok(&["push", program, "--port", &port, "--slot", "1"]);
            for scene in [&own, &other] {
                let what = format!("{} in {}", csv.display(), scene.display());
                let scene = scene.to_str().unwrap();
                let run = dir.path().join("run.csv");
                let out = cli(&[
                    "run",
                    "--port",
                    &port,
                    "--slot",
                    "1",
                    "--scene",
                    scene,
                    "-o",
                    run.to_str().unwrap(),
                ]);
                assert!(
                    out.status.success(),
                    "{what}: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
                let adapted = dir.path().join("adapt.csv");
                ok(&[
                    "adapt",
                    program,
                    "--scene",
                    scene,
                    "-o",
                    adapted.to_str().unwrap(),
                    "--rate",
                    "100",
                    "--max-speed",
                    "1.5",
                    "--max-acceleration",
                    "50",
                ]);
                assert_same_setpoints(&run, &adapted, &what);
                runs += 1;
            }
        }
    }
    println!("{runs} RAIL runs on the simulator equal adapt --rate 100");
}

/// The simulator's resident memory, KiB.
fn rss_kib(sim: &Sim) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{}/status", sim.child.id())).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap()
}

/// `teachonce demo`'s program and a simulator started with `link` (then its flash
/// image); the directory lives as long as the first.
fn demo_on_sim(link: &[&str]) -> (tempfile::TempDir, String, Sim) {
    let dir = tempfile::tempdir().unwrap();
    let (program, _) = demo(dir.path());
    let flash = dir.path().join("flash.img");
    let mut args = link.to_vec();
    args.extend(["--flash", flash.to_str().unwrap()]);
    let sim = Sim::start(&args);
    (dir, program, sim)
}

/// Issue 10: 4 MiB of zero bytes on the serial link (TCP) neither grow the
/// simulator's memory (it stays within 64 MiB of what it was) nor make it
/// unreachable: a push right after completes in seconds.
#[test]
fn four_mib_of_zero_bytes_leave_the_device_reachable() {
    use std::io::Write;
    let (_dir, program, sim) = demo_on_sim(&["--tcp", "127.0.0.1:0"]);
    let before = rss_kib(&sim);
    let mut flood = std::net::TcpStream::connect(&sim.first_line).unwrap();
    flood.write_all(&vec![0u8; 4 << 20]).unwrap();
    flood.flush().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(500));
    drop(flood);
    let begun = std::time::Instant::now();
    let out = ok(&["push", &program, "--tcp", &sim.first_line, "--slot", "0"]);
    assert!(out.starts_with("pushed "), "{out}");
    assert!(begun.elapsed().as_secs() < 30, "{:?}", begun.elapsed());
    let after = rss_kib(&sim);
    assert!(after < before + 64 * 1024, "{before} KiB -> {after} KiB");
}

/// Issue 10: a client that sends 3 bytes to the simulated CAN bus (less than a
/// frame record) and disconnects does not misalign the next client's records.
#[test]
fn a_partial_can_record_does_not_misalign_the_next_client() {
    use std::io::Write;
    let (_dir, program, sim) = demo_on_sim(&["--can", "127.0.0.1:0", "--fast", "--node", "5"]);
    let bus = format!("sim:{}", sim.first_line);
    let mut partial = std::net::TcpStream::connect(&sim.first_line).unwrap();
    partial.write_all(&[1, 2, 3]).unwrap();
    drop(partial);
    std::thread::sleep(std::time::Duration::from_millis(200));
    let out = ok(&[
        "push", &program, "--can", &bus, "--node", "5", "--tries", "4",
    ]);
    assert!(
        out.starts_with("pushed ") && out.contains(" 0 retries"),
        "{out}"
    );
}

/// Issue 10: a TCP client that connects and says nothing is disconnected after
/// `--idle-timeout-s`, so that the next one controls the device (while it is
/// connected, another may only read the status and stop).
#[test]
fn a_silent_client_is_disconnected_after_the_idle_timeout() {
    let (_dir, program, sim) =
        demo_on_sim(&["--tcp", "127.0.0.1:0", "--fast", "--idle-timeout-s", "1"]);
    let silent = std::net::TcpStream::connect(&sim.first_line).unwrap();
    // Past the timeout: the silent client is gone and the push controls.
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let out = ok(&["push", &program, "--tcp", &sim.first_line, "--slot", "0"]);
    assert!(out.starts_with("pushed "), "{out}");
    drop(silent);
}

/// Sends `request` as a COBS frame on `stream` and reads the reply.
fn station_call(
    stream: &mut std::net::TcpStream,
    seq: u16,
    request: teachonce_core::wire::Request,
) -> teachonce_core::wire::Reply {
    use std::io::{Read, Write};
    use teachonce_core::serial::{encode_frame, FrameAccumulator, MAX_FRAME};
    use teachonce_core::wire::{decode_datagram, encode_datagram, FromDevice, ToDevice};
    let mut datagram = [0u8; 256];
    let n = encode_datagram(&ToDevice { seq, request }, &mut datagram).unwrap();
    let mut frame = [0u8; 300];
    let m = encode_frame(&datagram[..n], &mut frame).unwrap();
    stream.write_all(&frame[..m]).unwrap();
    let mut acc: Box<FrameAccumulator<MAX_FRAME>> = Box::new(FrameAccumulator::new());
    let mut buf = [0u8; 1024];
    loop {
        let k = stream.read(&mut buf).unwrap();
        assert!(k > 0, "the simulator closed the station's connection");
        let mut got = None;
        acc.feed_datagrams(&buf[..k], |d| {
            if let Ok(FromDevice::Reply { seq: s, reply }) =
                decode_datagram::<FromDevice>(d.unwrap())
            {
                if s == seq {
                    got = Some(reply);
                }
            }
        });
        if let Some(r) = got {
            return r;
        }
    }
}

/// Issue 10: several TCP clients: while one runs the arm, a second station may
/// read the status and stop it (the run then ends stopped, by the host), and is
/// refused anything else.
#[test]
fn a_second_station_stops_a_run_another_started() {
    use teachonce_core::wire::{Reply, Request, RunState, PROTOCOL_VERSION};
    let dir = tempfile::tempdir().unwrap();
    let (program, scene) = demo(dir.path());
    let flash = dir.path().join("flash.img");
    // Real time, no bit-rate limit: the motion takes its seconds, the push does not.
    let sim = Sim::start(&[
        "--tcp",
        "127.0.0.1:0",
        "--baud",
        "0",
        "--flash",
        flash.to_str().unwrap(),
    ]);
    let addr = sim.first_line.clone();
    ok(&["push", &program, "--tcp", &addr, "--slot", "0"]);
    let run_csv = dir.path().join("run.csv");
    let run = Command::new(teachonce())
        .args([
            "run", "--tcp", &addr, "--slot", "0", "--scene", &scene, "-o",
        ])
        .arg(&run_csv)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The first client to connect controls: the run's, then the station.
    std::thread::sleep(std::time::Duration::from_millis(1000));
    let mut station = std::net::TcpStream::connect(&addr).unwrap();
    let hello = station_call(
        &mut station,
        1,
        Request::Hello {
            version: PROTOCOL_VERSION,
        },
    );
    assert!(matches!(hello, Reply::Hello { .. }), "{hello:?}");
    let running = std::time::Instant::now();
    loop {
        match station_call(&mut station, 2, Request::Status) {
            Reply::Status(s) if s.state == RunState::Running => break,
            other => assert!(running.elapsed().as_secs() < 20, "{other:?}"),
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let start = station_call(
        &mut station,
        3,
        Request::Start {
            slot: 0,
            telemetry_every: 10,
            config: teachonce_core::AdaptConfig::default(),
        },
    );
    assert!(
        matches!(
            start,
            Reply::Nak(teachonce_core::wire::Refusal::NotController)
        ),
        "{start:?}"
    );
    assert_eq!(station_call(&mut station, 4, Request::Stop), Reply::Ack);
    let out = run.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("stopped"), "{err}");
}
