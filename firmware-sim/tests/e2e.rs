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
    /// The line after the first (the pty's path with `--tcp ADDR --pty`).
    second_line: Option<String>,
}

impl Sim {
    fn start(args: &[&str]) -> Sim {
        Sim::start_logging(args, None)
    }

    /// With its log (`RUST_LOG=debug`: state changes, flash erases) in `log`.
    fn start_logging(args: &[&str], log: Option<&Path>) -> Sim {
        let stderr = match log {
            Some(path) => Stdio::from(std::fs::File::create(path).unwrap()),
            None => Stdio::null(),
        };
        let mut child = Command::new(env!("CARGO_BIN_EXE_teachonce-firmware-sim"))
            .args(args)
            .env("RUST_LOG", "debug")
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("start the simulator");
        let mut line = String::new();
        let mut out = BufReader::new(child.stdout.take().unwrap());
        out.read_line(&mut line).unwrap();
        let mut second = String::new();
        let both = args.contains(&"--tcp") && args.contains(&"--pty");
        if both {
            out.read_line(&mut second).unwrap();
        }
        Sim {
            child,
            first_line: line.trim().to_string(),
            second_line: both.then(|| second.trim().to_string()),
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

/// The simulator's default limits (`Limits::default`, the device scales within them)
/// as `adapt` options.
fn default_limit_args() -> Vec<String> {
    let l = teachonce_core::wire::Limits::default();
    [
        ("--max-speed", l.max_speed),
        ("--max-acceleration", l.max_acceleration),
        ("--max-angular-speed", l.max_angular_speed),
        ("--max-angular-acceleration", l.max_angular_acceleration),
    ]
    .iter()
    .flat_map(|(option, value)| [option.to_string(), value.to_string()])
    .collect()
}

/// [`assert_run_equals_adapt`] for slot 1 at 100 Hz within the simulator's default
/// limits.
fn assert_run_of_slot_1_equals_adapt(dir: &Path, port: &str, program: &str, scene: &str) {
    let defaults = default_limit_args();
    let defaults: Vec<&str> = defaults.iter().map(String::as_str).collect();
    assert_run_equals_adapt(dir, port, "1", program, scene, "100", &[], &defaults);
}

/// `run` of `slot` over the pty `port` in `scene` (with `run_args`) reports its rows
/// at `rate` Hz and writes what `adapt` of `program` in `scene` (with `adapt_args`)
/// writes, at f32 precision.
#[allow(clippy::too_many_arguments)]
fn assert_run_equals_adapt(
    dir: &Path,
    port: &str,
    slot: &str,
    program: &str,
    scene: &str,
    rate: &str,
    run_args: &[&str],
    adapt_args: &[&str],
) {
    let run = dir.join("run.csv");
    let mut args = vec!["run", "--port", port, "--slot", slot, "--scene", scene];
    args.extend_from_slice(run_args);
    args.extend_from_slice(&["-o", run.to_str().unwrap()]);
    let out = ok(&args);
    assert!(out.contains(&format!("rows at {rate} Hz")), "{out}");
    let adapted = dir.join("adapt.csv");
    let mut args = vec!["adapt", program, "--scene", scene, "--rate", rate];
    args.extend_from_slice(adapt_args);
    args.extend_from_slice(&["-o", adapted.to_str().unwrap()]);
    ok(&args);
    assert_same_setpoints(&run, &adapted, scene);
}

/// One matching rule on host and device (issue 19): a scene that also holds objects
/// of a kind the program does not use (perception reports them), listed first, and a
/// second cube under another name, runs on the device and streams what `adapt`
/// writes for it (before, `run` refused it: "scene object 0 has a kind the program
/// does not use", while `adapt` ignored it with a note).
#[test]
fn the_device_matches_a_scenes_objects_as_adapt_does() {
    let dir = tempfile::tempdir().unwrap();
    let (program, scene) = demo(dir.path());
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scene).unwrap()).unwrap();
    let objects = v["objects"].as_array_mut().unwrap();
    let mut mug = objects[0].clone();
    mug["name"] = "mug".into();
    mug["kind"] = "mug".into();
    mug["position"] = serde_json::json!([0.2, 0.3, 0.05]);
    let mut other_cube = objects[0].clone();
    other_cube["name"] = "cube2".into();
    other_cube["position"] = serde_json::json!([0.6, 0.1, 0.025]);
    objects.insert(0, mug);
    objects.push(other_cube);
    let crowded = dir.path().join("crowded.json");
    std::fs::write(&crowded, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    let flash = dir.path().join("flash.img");
    let sim = Sim::start(&["--pty", "--fast", "--flash", flash.to_str().unwrap()]);
    let port = sim.first_line.clone();
    ok(&["push", &program, "--port", &port, "--slot", "1"]);
    assert_run_of_slot_1_equals_adapt(dir.path(), &port, &program, crowded.to_str().unwrap());
}

/// A Franka Panda's limits on the device (`push --robot panda`): the device streams,
/// at 1 kHz over the pty, what `adapt --robot panda --rate 1000` writes (the same
/// time scaler and jerk filter; the quickstart's scenes need no joint-space slowing).
#[test]
fn with_the_panda_limits_the_device_streams_what_adapt_robot_panda_writes() {
    let dir = tempfile::tempdir().unwrap();
    let (program, _) = demo(dir.path());
    let flash = dir.path().join("flash.img");
    let sim = Sim::start(&["--pty", "--fast", "--flash", flash.to_str().unwrap()]);
    let port = sim.first_line.clone();
    let out = ok(&[
        "push", &program, "--port", &port, "--slot", "1", "--robot", "panda",
    ]);
    assert!(out.contains("limits of panda (x0.95)"), "{out}");
    let limits = ok(&["limits", "--port", &port]);
    assert!(
        limits.contains("jerk 6175 m/s^3") && limits.contains("angular jerk 11875 rad/s^3"),
        "{limits}"
    );
    for scene in ["scene-moved.json", "scene-swapped-sides.json"] {
        let scene = dir.path().join(scene).display().to_string();
        assert_run_equals_adapt(
            dir.path(),
            &port,
            "1",
            &program,
            &scene,
            "1000",
            &["--telemetry-rate", "1000"],
            &["--robot", "panda"],
        );
    }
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
    assert_run_of_slot_1_equals_adapt(dir.path(), &port, &program, &scene);
    // What the helper's `adapt` wrote.
    let adapted = dir.path().join("adapt.csv");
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
/// missing. On the real-time clock (the device ticks at its rate, as a real one).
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
            // Loud: one line naming the rows missing (lost on the link and gone
            // from the device's ring before they were fetched again); nothing is
            // written. The
            // scene and the control requests get through (the serial framing
            // corrects the corrupted bytes), so "no reply to" fails the test.
            assert!(
                err.contains("telemetry rows are missing") && err.lines().count() == 1,
                "{err}"
            );
            assert!(!run.exists(), "{err}");
            loud += 1;
        }
    }
    eprintln!("under loss: {complete} runs with every row, {loud} failed naming the rows missing");
    // On the real-time clock the host fetches lost rows again while the ring still
    // holds them (3 of 3 here on the 2-core VM): refetch works under these faults.
    assert!(complete >= 1, "no run under loss gave every row");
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
        "--max-angular-speed",
        "6",
        "--max-angular-acceleration",
        "200",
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
        err.contains(
            "takes this request only authenticated; fix: pass the device's key: --key FILE"
        ) && err.lines().count() == 1,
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
    // The session refuses the wrong key's tags before the program's is looked at.
    assert!(
        !out.status.success() && err.contains("the request's tag does not match"),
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
                    "--max-angular-speed",
                    "6",
                    "--max-angular-acceleration",
                    "200",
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

/// Issue 10: a client that receives a run's telemetry is not idle. On the virtual
/// clock the device has no watchdog, so `run` sends no heartbeats while the
/// telemetry flows: a run streaming for longer than `--idle-timeout-s` completes
/// (slowed to the least speed a device takes, 10 mm/s: minutes of motion, about a
/// second of wall time).
#[test]
fn a_client_receiving_telemetry_is_not_idle() {
    let (dir, program, sim) = demo_on_sim(&[
        "--tcp",
        "127.0.0.1:0",
        "--fast",
        "--baud",
        "0",
        "--max-speed",
        "0.01",
        "--idle-timeout-s",
        "0.2",
    ]);
    let addr = sim.first_line.clone();
    ok(&["push", &program, "--tcp", &addr, "--slot", "0"]);
    let scene = dir.path().join("scene-cube-turned.json");
    let out = dir.path().join("run.csv");
    let begun = std::time::Instant::now();
    let said = ok(&[
        "run",
        "--tcp",
        &addr,
        "--slot",
        "0",
        "--scene",
        scene.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    let took = begun.elapsed();
    assert!(said.starts_with("ran slot 0"), "{said}");
    assert!(
        took > std::time::Duration::from_millis(400),
        "the run took {took:?}: too short to outlast the idle timeout"
    );
}

/// Issue 10: on the simulated CAN bus a second client is a station as on TCP (its
/// frame records are parsed and answered per client, not read as COBS bytes): it
/// reads the status of a run another client started, and stops it.
#[test]
fn a_can_station_reads_and_stops_a_run_another_started() {
    let dir = tempfile::tempdir().unwrap();
    let (program, scene) = demo(dir.path());
    let flash = dir.path().join("flash.img");
    let log = dir.path().join("sim.log");
    // Real time: the motion takes its seconds.
    let sim = Sim::start_logging(
        &[
            "--can",
            "127.0.0.1:0",
            "--node",
            "4",
            "--flash",
            flash.to_str().unwrap(),
        ],
        Some(&log),
    );
    let bus = format!("sim:{}", sim.first_line);
    let link = ["--can", bus.as_str(), "--node", "4"];
    let mut push = vec!["push", program.as_str(), "--slot", "0"];
    push.extend(link);
    ok(&push);
    let run_csv = dir.path().join("run.csv");
    let run = Command::new(teachonce())
        .args(["run", "--slot", "0", "--scene", &scene])
        .args(link)
        .arg("-o")
        .arg(&run_csv)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The first client to connect controls: the run's, then the stations.
    wait_for_log(&log, "-> Running", 1);
    let mut status = vec!["status", "--json"];
    status.extend(link);
    let s: serde_json::Value = serde_json::from_str(&ok(&status)).unwrap();
    assert_eq!(s["state"], "running", "{s}");
    let mut stop = vec!["stop"];
    stop.extend(link);
    let said = ok(&stop);
    assert!(said.contains("stopped at t = "), "{said}");
    let out = run.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("stopped by the host"),
        "{err}"
    );
}

/// Sends `request` as a COBS frame on `stream` and reads the reply.
fn station_call(stream: &mut std::net::TcpStream, seq: u16, request: Request) -> Reply {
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

/// Issue 18: `teachonce stop` sends Stop before anything else (no hello first: a
/// hello that fails, or takes a stale reply for its own, must not leave the arm
/// moving). A listener that never answers sees Stop as the first request, sent
/// again until `stop` gives up, which then fails naming the link.
#[test]
fn stop_sends_stop_before_the_hello() {
    use std::io::Read;
    use teachonce_core::serial::{FrameAccumulator, MAX_FRAME};
    use teachonce_core::wire::{decode_datagram, Request, ToDevice};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let device = std::thread::spawn(move || {
        let (mut stream, _) = listener.accept().unwrap();
        let mut acc: Box<FrameAccumulator<MAX_FRAME>> = Box::new(FrameAccumulator::new());
        let mut requests = Vec::new();
        let mut buf = [0u8; 1024];
        while let Ok(k) = stream.read(&mut buf) {
            if k == 0 {
                break;
            }
            acc.feed_datagrams(&buf[..k], |d| {
                if let Ok(m) = decode_datagram::<ToDevice>(d.unwrap()) {
                    requests.push(m.request);
                }
            });
        }
        requests
    });
    let out = Command::new(teachonce())
        .args(["stop", "--tcp", &addr, "--timeout-ms", "50", "--tries", "3"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains(&addr), "{err}");
    let requests = device.join().unwrap();
    assert!(!requests.is_empty());
    assert!(requests.iter().all(|r| *r == Request::Stop), "{requests:?}");
}

/// Issue 10: several TCP clients: while one runs the arm, a second station may
/// read the status and stop it (the run then ends stopped, by the host), and is
/// refused anything else.
#[test]
fn a_second_tcp_client_stops_a_run_another_started() {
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
        matches!(start, Reply::Nak(Refusal::NotController)),
        "{start:?}"
    );
    // A station of another version is refused and leaves the controller's session
    // as it was: the run's heartbeats are still taken (else its client fails and
    // the watchdog stops the arm within 0.6 s).
    let other = station_call(
        &mut station,
        4,
        Request::Hello {
            version: PROTOCOL_VERSION - 1,
        },
    );
    assert!(
        matches!(other, Reply::Nak(Refusal::VersionMismatch { .. })),
        "{other:?}"
    );
    std::thread::sleep(std::time::Duration::from_millis(800));
    let still = station_call(&mut station, 5, Request::Status);
    assert!(
        matches!(&still, Reply::Status(s) if s.state == RunState::Running),
        "{still:?}"
    );
    assert_eq!(station_call(&mut station, 6, Request::Stop), Reply::Ack);
    let out = run.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("stopped by the host: braked to rest in"),
        "{err}"
    );
    // At rest within the documented bound at the default limits (1.5 m/s, 50 m/s²,
    // 6 rad/s, 200 rad/s², 1 kHz): 0.03 s plus a tick, 22.5 mm plus a tick's 1.5 mm.
    // (The run's client has gone: the next connection controls.)
    drop(station);
    let end = status_json(&addr, None);
    let braking = &end["braking"];
    assert_eq!(end["reason"], "host", "{end}");
    assert!(
        braking["braking_ms"].as_u64().unwrap() <= 31
            && braking["braking_mm"].as_u64().unwrap() <= 24,
        "{end}"
    );
}

// ---------------------------------------------------------------------------
// Behaviors: the device's executive over the pty (issue 9's scenarios).

/// `stir` (T5: spoon, bowl) and `place` (T4: object, destination) learned from
/// `teachonce synth`'s first demonstrations, and their scenes' objects and start.
struct Tasks {
    dir: tempfile::TempDir,
    stir: String,
    place: String,
    objects: Vec<serde_json::Value>,
    start: serde_json::Value,
}

fn tasks() -> Tasks {
    let dir = tempfile::tempdir().unwrap();
    let synth = dir.path().join("synth");
    ok(&["synth", "--series", "T4,T5", "-o", synth.to_str().unwrap()]);
    let mut objects = Vec::new();
    let mut start = serde_json::Value::Null;
    let mut learn = |task: &str, name: &str| {
        let base = synth.join(task).join(format!("{task}_d01"));
        let scene = base.with_extension("scene.json");
        let program = dir.path().join(format!("{name}.json"));
        ok(&[
            "learn",
            base.with_extension("csv").to_str().unwrap(),
            "--scene",
            scene.to_str().unwrap(),
            "-o",
            program.to_str().unwrap(),
        ]);
        let text = std::fs::read_to_string(&scene).unwrap();
        let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
        for mut o in json["objects"].as_array().unwrap().clone() {
            // The synthetic spoon's origin is its tip and the gripper takes it by the
            // handle 12 cm above: its radius covers the handle, so that the
            // simulated gripper holds it.
            if o["kind"] == "spoon" {
                o["radius"] = 0.15.into();
            }
            objects.push(o);
        }
        start = json["start"].take();
        program.display().to_string()
    };
    let place = learn("T4", "place");
    let stir = learn("T5", "stir");
    Tasks {
        dir,
        stir,
        place,
        objects,
        start,
    }
}

impl Tasks {
    /// A timeline file: per entry its time and the kinds present from then on.
    fn timeline(&self, file: &str, entries: &[(f64, &[&str])]) -> String {
        let json: Vec<serde_json::Value> = entries
            .iter()
            .map(|(t, kinds)| {
                let objects: Vec<_> = kinds
                    .iter()
                    .map(|k| self.objects.iter().find(|o| o["kind"] == *k).unwrap())
                    .collect();
                serde_json::json!({"t": t, "scene": {"start": self.start, "objects": objects}})
            })
            .collect();
        let path = self.dir.path().join(file);
        std::fs::write(&path, serde_json::to_string_pretty(&json).unwrap()).unwrap();
        path.display().to_string()
    }

    fn path(&self, file: &str) -> String {
        self.dir.path().join(file).display().to_string()
    }
}

/// One printed executive event: time, behavior, segment, what.
#[derive(Debug, Clone, PartialEq)]
struct Said {
    t: f64,
    who: String,
    segment: u16,
    what: String,
}

fn said(stdout: &str) -> Vec<Said> {
    stdout
        .lines()
        .filter_map(|l| {
            let (t, rest) = l.trim().split_once(" s  ")?;
            let (who, rest) = rest.split_once("  segment ")?;
            let (segment, what) = rest.split_once(": ")?;
            Some(Said {
                t: t.trim().parse().ok()?,
                who: who.to_string(),
                segment: segment.parse().ok()?,
                what: what.to_string(),
            })
        })
        .collect()
}

fn first_said<'a>(events: &'a [Said], who: &str, what: &str) -> &'a Said {
    events
        .iter()
        .find(|e| e.who == who && e.what.starts_with(what))
        .unwrap_or_else(|| panic!("no `{who}: {what}` in {events:#?}"))
}

/// A row of EXEC.csv: t, position, gripper, segment, behavior.
struct Row {
    t: f64,
    p: [f64; 3],
    gripper: f64,
    segment: u16,
    behavior: String,
}

fn exec_rows(path: &str) -> Vec<Row> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "t,x,y,z,qw,qx,qy,qz,gripper,segment,behavior"
    );
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let n = |i: usize| f[i].parse::<f64>().unwrap();
            Row {
                t: n(0),
                p: [n(1), n(2), n(3)],
                gripper: n(8),
                segment: f[9].parse().unwrap(),
                behavior: f[10].to_string(),
            }
        })
        .collect()
}

/// Telemetry at every tick (1 kHz): no step between consecutive setpoints faster
/// than the device's speed limit, the held arm included (rows apart by several
/// ticks moved at most that far).
fn assert_within_speed(rows: &[Row], limit: f64) {
    for w in rows.windows(2) {
        let dt = w[1].t - w[0].t;
        let d = (0..3)
            .map(|i| (w[1].p[i] - w[0].p[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(dt > 0.0, "rows out of order at {}", w[0].t);
        assert!(
            d <= limit * 1.01 * dt.max(1e-3) + 1e-6,
            "{} m in {dt} s at t = {} ({} -> {})",
            d,
            w[0].t,
            w[0].behavior,
            w[1].behavior
        );
    }
}

/// Runs `behaviors` over `timeline` on the device at `port` and on the host
/// (`--dry-run`, the same core code): the two EXEC.csv are equal, byte for byte.
/// Returns the device's events, its rows and whether it exited 0.
fn run_both(
    tasks: &Tasks,
    port: &str,
    behaviors: &str,
    timeline: &str,
    prio: u8,
) -> (Vec<Said>, Vec<Row>, bool) {
    let tag = behaviors.replace([',', '@', '.'], "_");
    let device = tasks.path(&format!("{tag}-device.csv"));
    let host = tasks.path(&format!("{tag}-host.csv"));
    let common = [
        "--behaviors",
        behaviors,
        "--timeline",
        timeline,
        "--telemetry-rate",
        "1000",
    ];
    let on_device = cli(&[&["run", "--port", port, "-o", &device][..], &common].concat());
    let stir = format!("stir:{prio}={}", tasks.stir);
    let place = format!("place={}", tasks.place);
    let on_host = cli(&[
        &[
            "run",
            "--dry-run",
            "--program",
            &stir,
            "--program",
            &place,
            "-o",
            &host,
        ][..],
        &common,
    ]
    .concat());
    let (a, b) = (
        String::from_utf8_lossy(&on_device.stdout),
        String::from_utf8_lossy(&on_host.stdout),
    );
    assert_eq!(
        std::fs::read(&device).unwrap(),
        std::fs::read(&host).unwrap(),
        "device and host computation differ\n{a}\n{b}"
    );
    assert_eq!(said(&a), said(&b), "events differ");
    assert_eq!(on_device.status.code(), on_host.status.code());
    (said(&a), exec_rows(&device), on_device.status.success())
}

fn push_behavior(port: &str, program: &str, slot: &str, name: &str, priority: &str) {
    ok(&[
        "push",
        program,
        "--port",
        port,
        "--slot",
        slot,
        "--name",
        name,
        "--priority",
        priority,
    ]);
}

/// The state of `stir` whose condition first needs the bowl (the transfer to it),
/// from `inspect`.
fn transfer_to_bowl(tasks: &Tasks) -> u16 {
    let text = ok(&["inspect", &tasks.stir]);
    text.lines()
        .find_map(|l| {
            let l = l.trim().strip_prefix("s_")?;
            let (k, rest) = l.split_once(": c = {")?;
            rest.starts_with("spoon, bowl}").then(|| k.parse().unwrap())
        })
        .expect("a state from the spoon to the bowl")
}

/// `stir` (with `stir_priority`) in slot 0 and `place` in slot 1 of a fresh
/// simulator on a pty; `behaviors` run over the timeline of kinds present (see
/// [`run_both`]), which must end with every behavior finished.
fn scenario(
    stir_priority: u8,
    behaviors: &str,
    timeline: &[(f64, &[&str])],
) -> (Tasks, Vec<Said>, Vec<Row>) {
    let tasks = tasks();
    let flash = tasks.path("flash.img");
    let sim = Sim::start(&["--pty", "--fast", "--baud", "0", "--flash", &flash]);
    let port = sim.first_line.clone();
    let priority = stir_priority.to_string();
    push_behavior(&port, &tasks.stir, "0", "stir", &priority);
    push_behavior(&port, &tasks.place, "1", "place", "0");
    let timeline = tasks.timeline("timeline.json", timeline);
    // A misspelt behavior: one line naming the stored one, nothing written (issue 19).
    let never = tasks.path("never.csv");
    let out = cli(&[
        "run",
        "--port",
        &port,
        "--behaviors",
        "stri,place",
        "--timeline",
        &timeline,
        "-o",
        &never,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.lines().count() == 1
            && err.contains("no slot holds a behavior `stri` (behaviors: stir in slot 0, place in slot 1); fix: did you mean `stir`?"),
        "{err}"
    );
    assert!(!Path::new(&never).exists());
    let (events, rows, success) = run_both(&tasks, &port, behaviors, &timeline, stir_priority);
    assert!(success, "{events:#?}");
    (tasks, events, rows)
}

/// T5 on the simulator over the pty: `stir,place`, the bowl appearing at 6 s.
/// Stir takes the spoon, pauses before the transfer to the bowl (place refused
/// meanwhile: the gripper holds the spoon), resumes at 6 s, stirs, puts the spoon
/// back, finishes; then place runs and finishes. Every setpoint within the speed
/// limit; the device's EXEC.csv equals the host's computation.
#[test]
fn t5_stir_waits_for_the_bowl_then_place_runs() {
    let (tasks, events, rows) = scenario(
        0,
        "stir,place",
        &[
            (0.0, &["spoon", "object", "destination"]),
            (6.0, &["spoon", "object", "destination", "bowl"]),
        ],
    );
    let pause = first_said(&events, "stir", "paused");
    assert_eq!(pause.what, "paused: waiting for `bowl`");
    assert_eq!(pause.segment, transfer_to_bowl(&tasks));
    assert!(pause.t < 6.0);
    // It holds the spoon there: the gripper closed since the grasp.
    let at_pause = rows
        .iter()
        .rev()
        .find(|r| r.t <= pause.t && r.behavior == "stir")
        .unwrap();
    assert!(at_pause.gripper < 0.03, "gripper {}", at_pause.gripper);
    let refused = events
        .iter()
        .find(|e| e.who == "place" && e.t >= pause.t && e.what.starts_with("refused"))
        .unwrap();
    assert_eq!(refused.what, "refused: gripper held by `stir`");
    let resumed = first_said(&events, "stir", "resumed");
    assert!((6.0..6.01).contains(&resumed.t), "{resumed:?}");
    assert_eq!(resumed.segment, pause.segment);
    let stir_done = first_said(&events, "stir", "finished");
    assert_eq!(stir_done.what, "finished");
    let place_start = first_said(&events, "place", "started");
    assert!(place_start.t >= stir_done.t);
    assert!(first_said(&events, "place", "finished").t > place_start.t);
    // No motion while it waits; then the stirring in the bowl, the spoon back (the
    // gripper opens again where it took the spoon), all before place moves.
    assert!(!rows.iter().any(|r| r.t > pause.t && r.t < 6.0));
    let spoon = tasks.objects.iter().find(|o| o["kind"] == "spoon").unwrap();
    let spoon: Vec<f64> = (0..3)
        .map(|i| spoon["position"][i].as_f64().unwrap())
        .collect();
    let release = rows
        .windows(2)
        .find(|w| {
            w[0].t > 6.0 && w[0].behavior == "stir" && w[0].gripper < 0.04 && w[1].gripper >= 0.04
        })
        .map(|w| &w[1])
        .expect("stir opens the gripper again");
    let d = (0..3)
        .map(|i| (release.p[i] - spoon[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(d < 0.15, "the spoon is put down {d} m from where it was");
    assert!(rows
        .iter()
        .any(|r| r.behavior == "stir" && r.segment == pause.segment + 1));
    let last_stir = rows.iter().rposition(|r| r.behavior == "stir").unwrap();
    assert!(rows[last_stir..]
        .iter()
        .skip(1)
        .all(|r| r.behavior == "place"));
    assert_within_speed(&rows, 1.5);
}

/// The spoon absent at first: stir pauses before it (holding nothing), place runs
/// first; stir resumes once the spoon appears and place is done.
#[test]
fn spoon_absent_at_first_place_runs_first_then_stir() {
    let (_tasks, events, rows) = scenario(
        0,
        "stir,place",
        &[
            (0.0, &["bowl", "object", "destination"]),
            (8.0, &["spoon", "bowl", "object", "destination"]),
        ],
    );
    let pause = first_said(&events, "stir", "paused");
    assert_eq!(pause.what, "paused: waiting for `spoon`");
    let place_start = first_said(&events, "place", "started");
    assert!(place_start.t <= pause.t + 0.01);
    let resumed = first_said(&events, "stir", "resumed");
    let place_done = first_said(&events, "place", "finished");
    assert!(resumed.t >= 8.0 && resumed.t >= place_done.t, "{resumed:?}");
    first_said(&events, "stir", "finished");
    assert_within_speed(&rows, 1.5);
}

/// A higher-priority behavior requested mid-run takes the arm at the next safe
/// point only: place holds the object from its grasp to its release, so stir
/// (priority 5, requested at 3 s) starts at the boundary after the release; place
/// resumes (with an approach move from where stir left the arm) and finishes.
#[test]
fn a_higher_priority_behavior_takes_over_at_the_next_safe_point() {
    let all: &[&str] = &["spoon", "bowl", "object", "destination"];
    let (_tasks, events, rows) = scenario(5, "place,stir@3", &[(0.0, all)]);
    let requested = first_said(&events, "stir", "requested");
    assert_eq!(
        (requested.t, requested.what.as_str()),
        (3.0, "requested, priority 5")
    );
    let preempted = first_said(&events, "place", "preempted");
    assert_eq!(preempted.what, "preempted by `stir`");
    // Not before place let the object go: its gripper is open again at the boundary.
    let at = rows
        .iter()
        .rev()
        .find(|r| r.t <= preempted.t && r.behavior == "place")
        .unwrap();
    let open = rows.iter().find(|r| r.behavior == "place").unwrap().gripper;
    assert!(at.gripper >= open - 1e-3, "place still holds the object");
    assert!(rows
        .iter()
        .any(|r| r.behavior == "place" && r.gripper < open - 0.02 && r.t < preempted.t));
    let started = first_said(&events, "stir", "started");
    assert_eq!(started.t, preempted.t);
    let stir_done = first_said(&events, "stir", "finished");
    let resumed = first_said(&events, "place", "resumed");
    assert!(resumed.t >= stir_done.t);
    first_said(&events, "place", "finished");
    assert_within_speed(&rows, 1.5);
}

/// A raw client of the device over TCP: COBS frames of request datagrams, as the
/// host's client sends them, to send what the CLI never would.
struct Raw {
    stream: std::net::TcpStream,
    seq: u16,
    frames: teachonce_core::serial::FrameAccumulator<{ teachonce_core::serial::MAX_FRAME }>,
}

impl Raw {
    fn connect(addr: &str) -> Raw {
        let stream = std::net::TcpStream::connect(addr).unwrap();
        stream
            .set_read_timeout(Some(std::time::Duration::from_millis(100)))
            .unwrap();
        let mut raw = Raw {
            stream,
            seq: 100,
            frames: teachonce_core::serial::FrameAccumulator::new(),
        };
        let hello = raw.call(Request::Hello {
            version: teachonce_core::wire::PROTOCOL_VERSION,
        });
        assert!(matches!(hello, Reply::Hello { .. }), "{hello:?}");
        raw
    }

    /// Sends `request`, returns its reply (events are skipped).
    fn call(&mut self, request: Request) -> Reply {
        use std::io::{Read, Write};
        use teachonce_core::wire::ToDevice;
        self.seq = self.seq.wrapping_add(1);
        let mut datagram = [0u8; teachonce_core::wire::MAX_DATAGRAM];
        let n = teachonce_core::wire::encode_datagram(
            &ToDevice {
                seq: self.seq,
                request,
            },
            &mut datagram,
        )
        .unwrap();
        let mut frame = [0u8; teachonce_core::serial::MAX_FRAME];
        let m = teachonce_core::serial::encode_frame(&datagram[..n], &mut frame).unwrap();
        self.stream.write_all(&frame[..m]).unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let mut buf = [0u8; 4096];
        while std::time::Instant::now() < deadline {
            let got = match self.stream.read(&mut buf) {
                Ok(0) => panic!("the device closed the link"),
                Ok(k) => k,
                Err(_) => continue,
            };
            let replies = replies_in(&mut self.frames, &buf[..got]);
            if let Some((_, reply)) = replies.into_iter().find(|(s, _)| *s == self.seq) {
                return reply;
            }
        }
        panic!("no reply");
    }
}

use teachonce_core::wire::{Refusal, Reply, Request};

/// The device's replies (with their sequence numbers) in `bytes` from a serial link.
fn replies_in(
    frames: &mut teachonce_core::serial::FrameAccumulator<{ teachonce_core::serial::MAX_FRAME }>,
    bytes: &[u8],
) -> Vec<(u16, Reply)> {
    use teachonce_core::wire::FromDevice;
    let mut replies = Vec::new();
    frames.feed_datagrams(bytes, |d| {
        if let Some(Ok(FromDevice::Reply { seq, reply })) = d
            .ok()
            .map(teachonce_core::wire::decode_datagram::<FromDevice>)
        {
            replies.push((seq, reply));
        }
    });
    replies
}

/// A TCP proxy between one client and `target` that records what the client sent.
fn recording_proxy(target: String) -> (String, std::thread::JoinHandle<Vec<u8>>) {
    use std::io::{Read, Write};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let handle = std::thread::spawn(move || {
        let (mut client, _) = listener.accept().unwrap();
        let mut device = std::net::TcpStream::connect(&target).unwrap();
        let mut back = device.try_clone().unwrap();
        let mut to_client = client.try_clone().unwrap();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = back.read(&mut buf) {
                if n == 0 || to_client.write_all(&buf[..n]).is_err() {
                    break;
                }
            }
        });
        let mut recorded = Vec::new();
        let mut buf = [0u8; 4096];
        while let Ok(n) = client.read(&mut buf) {
            if n == 0 {
                break;
            }
            recorded.extend_from_slice(&buf[..n]);
            device.write_all(&buf[..n]).unwrap();
        }
        let _ = device.shutdown(std::net::Shutdown::Both);
        recorded
    });
    (addr, handle)
}

/// Sectors the simulator has erased so far, from its log.
fn erases(log: &Path) -> usize {
    std::fs::read_to_string(log)
        .unwrap()
        .lines()
        .filter_map(|l| {
            l.split(", ")
                .nth(1)?
                .strip_suffix(" sectors erased since start")
        })
        .filter_map(|n| n.parse().ok())
        .next_back()
        .unwrap_or(0)
}

/// What a slot holds, from `teachonce status --json`.
fn status_json(addr: &str, key: Option<&Path>) -> serde_json::Value {
    let mut args = vec!["status", "--tcp", addr, "--json"];
    if let Some(k) = key {
        args.extend(["--key", k.to_str().unwrap()]);
    }
    serde_json::from_str(&ok(&args)).unwrap()
}

/// On a keyed device every state-changing request without a valid tag is refused
/// (the CLI's and raw ones, `Stop` excepted); fake uploads erase nothing; a verbatim
/// replay of a signed push captured by a proxy changes nothing, in the same power-up
/// and after a restart; a rollback to an older signed version is refused unless
/// asked for.
#[test]
fn keyed_device_refuses_untagged_requests_replays_and_rollbacks() {
    let dir = tempfile::tempdir().unwrap();
    let (program, scene) = demo(dir.path());
    let key = dir.path().join("device.key");
    std::fs::write(&key, [0x42u8; 32]).unwrap();
    let k = key.to_str().unwrap();
    let flash = dir.path().join("flash.img");
    let log = dir.path().join("sim.log");
    let args = [
        "--tcp",
        "127.0.0.1:0",
        "--fast",
        "--key",
        k,
        "--flash",
        flash.to_str().unwrap(),
    ];
    let sim = Sim::start_logging(&args, Some(&log));
    let addr = sim.first_line.clone();
    // The first push (version 1) through a proxy that records it.
    let (proxy, recorded) = recording_proxy(addr.clone());
    let out = ok(&["push", &program, "--tcp", &proxy, "--key", k]);
    assert!(
        out.contains("version 1, CRC") && out.contains(", signed"),
        "{out}"
    );
    let capture = recorded.join().unwrap();
    assert!(capture.len() > 1000);
    let out = ok(&["push", &program, "--tcp", &addr, "--key", k]);
    assert!(out.contains("slot sequence 2, version 2"), "{out}");
    let before = status_json(&addr, None)["slots"][0].clone();
    assert_eq!(
        (before["sequence"].as_u64(), before["signed"].as_bool()),
        (Some(2), Some(true))
    );
    // Without the key: refused, one line naming the fix.
    for cmd in [
        vec!["limits", "--tcp", &addr, "--max-speed", "1"],
        vec!["pause", "--tcp", &addr],
        vec!["resume", "--tcp", &addr],
        vec!["push", &program, "--tcp", &addr],
    ] {
        let out = cli(&cmd);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("takes this request only authenticated"),
            "{cmd:?}: {err}"
        );
    }
    let untagged_run = dir.path().join("untagged.csv");
    let out = cli(&[
        "run",
        "--tcp",
        &addr,
        "--scene",
        &scene,
        "-o",
        untagged_run.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("refused the scene") && !untagged_run.exists(),
        "{err}"
    );
    // Raw requests: every state-changing one refused untagged or with a bad tag.
    let erased = erases(&log);
    assert!(erased > 0, "the pushes erased nothing?");
    let mut raw = Raw::connect(&addr);
    let limits = teachonce_core::wire::Limits {
        max_speed: 1e38,
        ..Default::default()
    };
    let scene_update = teachonce_core::wire::SceneUpdate {
        tool: teachonce_core::Pose::IDENTITY,
        objects: heapless::Vec::new(),
    };
    let Reply::SlotInfo(Some(info)) = raw.call(Request::SlotInfo { slot: 0 }) else {
        panic!("slot 0 is empty")
    };
    let header = |version| teachonce_core::wire::UploadHeader {
        slot: 0,
        kind: teachonce_core::wire::ProgramKind::Program,
        len: info.len,
        crc: info.crc,
        samples: info.samples,
        frames: info.frames,
        segments: info.segments,
        tag: Some([7; 32]),
        behavior: None,
        version,
        rollback: true,
    };
    let state_changing = [
        Request::SetLimits(limits),
        Request::Scene(scene_update.clone()),
        Request::SceneAt {
            at: 1.0,
            scene: scene_update,
        },
        Request::Start {
            slot: 0,
            telemetry_every: 1,
            config: teachonce_core::AdaptConfig::default(),
        },
        Request::Pause,
        Request::Resume,
        Request::BeginUpload(header(9)),
        Request::Chunk {
            offset: 0,
            data: heapless::Vec::from_slice(&[1, 2, 3]).unwrap(),
        },
        Request::Commit,
        Request::AbortUpload,
        Request::Heartbeat,
        Request::QueueBehavior {
            slot: 0,
            priority: None,
            at: 0.0,
        },
        Request::CancelBehavior { slot: 0 },
        Request::StartBehaviors {
            telemetry_every: 1,
            config: teachonce_core::AdaptConfig::default(),
        },
    ];
    // The list and the requests taken from anyone cover every kind of request
    // (postcard's first byte: the variant) but the authenticated envelope.
    let kind = |r: &Request| postcard::to_allocvec(r).unwrap()[0];
    let open = [
        Request::Hello { version: 0 },
        Request::Status,
        Request::SlotInfo { slot: 0 },
        Request::GetLimits,
        Request::OpenSession,
        Request::Stop,
        Request::Rows { from: 0, to: 1 },
    ];
    assert!(open
        .iter()
        .all(teachonce_core::device::session::open_to_anyone));
    assert!(!state_changing
        .iter()
        .any(teachonce_core::device::session::open_to_anyone));
    let envelope =
        kind(&teachonce_core::device::session::seal(&[1; 32], 1, 1, &Request::Pause).unwrap());
    let mut kinds: Vec<u8> = state_changing.iter().chain(&open).map(kind).collect();
    kinds.push(envelope);
    kinds.sort_unstable();
    // A kind the wire knows decodes from its one byte, or runs out of bytes.
    let known = (0..127u8)
        .take_while(|k| {
            matches!(
                postcard::from_bytes::<Request>(&[*k]),
                Ok(_) | Err(postcard::Error::DeserializeUnexpectedEnd)
            )
        })
        .count();
    assert_eq!(
        kinds,
        (0..known as u8).collect::<Vec<_>>(),
        "a kind of request is not tested"
    );
    let Reply::Session { nonce, counter } = raw.call(Request::OpenSession) else {
        panic!("no session")
    };
    for (i, r) in state_changing.iter().enumerate() {
        assert_eq!(
            raw.call(r.clone()),
            Reply::Nak(Refusal::Unauthenticated),
            "{r:?}"
        );
        let forged =
            teachonce_core::device::session::seal(&[0x43; 32], nonce, counter + 1 + i as u32, r)
                .unwrap();
        assert_eq!(raw.call(forged), Reply::Nak(Refusal::BadTag), "{r:?}");
    }
    // Stop is taken from anyone (nothing runs: refused for that reason only).
    assert!(matches!(
        raw.call(Request::Stop),
        Reply::Nak(Refusal::NotRunning { .. })
    ));
    // A flood of fake uploads erases nothing.
    for v in 0..200 {
        assert_eq!(
            raw.call(Request::BeginUpload(header(10 + v))),
            Reply::Nak(Refusal::Unauthenticated)
        );
    }
    assert_eq!(
        raw.call(Request::GetLimits),
        Reply::Limits(Default::default())
    );
    drop(raw);
    // The captured push, replayed verbatim: nothing changes, nothing is erased.
    // The device's refusals of the replayed authenticated requests.
    let replay = |addr: &str| -> Vec<Refusal> {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(addr).unwrap();
        s.write_all(&capture).unwrap();
        s.set_read_timeout(Some(std::time::Duration::from_millis(1500)))
            .unwrap();
        let mut frames = teachonce_core::serial::FrameAccumulator::new();
        let mut refusals = Vec::new();
        let mut buf = [0u8; 4096];
        while let Ok(n @ 1..) = s.read(&mut buf) {
            for (_, reply) in replies_in(&mut frames, &buf[..n]) {
                if let Reply::Nak(r) = reply {
                    refusals.push(r);
                }
            }
        }
        refusals
    };
    let refusals = replay(&addr);
    assert!(
        !refusals.is_empty()
            && refusals
                .iter()
                .all(|r| matches!(r, Refusal::Replayed { .. })),
        "{refusals:?}"
    );
    assert_eq!(status_json(&addr, None)["slots"][0], before);
    assert_eq!(erases(&log), erased, "the replay erased flash");
    drop(sim);
    // After a restart (a new session nonce from the boot counter in flash) too.
    let log2 = dir.path().join("sim2.log");
    let sim = Sim::start_logging(&args, Some(&log2));
    let addr = sim.first_line.clone();
    let refusals = replay(&addr);
    // Another power-up, another nonce: the old tags do not match.
    assert!(
        !refusals.is_empty() && refusals.iter().all(|r| *r == Refusal::BadTag),
        "{refusals:?}"
    );
    assert_eq!(status_json(&addr, None)["slots"][0], before);
    assert_eq!(erases(&log2), 0, "the replay after a restart erased flash");
    // Rollback: an older signed version is refused, unless asked for.
    let out = cli(&[
        "push",
        &program,
        "--tcp",
        &addr,
        "--key",
        k,
        "--version",
        "1",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("version 1 is not above the slot's version 2"),
        "{err}"
    );
    assert_eq!(status_json(&addr, None)["slots"][0], before);
    let out = ok(&[
        "push",
        &program,
        "--tcp",
        &addr,
        "--key",
        k,
        "--version",
        "1",
        "--allow-rollback",
    ]);
    assert!(out.contains("slot sequence 3, version 1"), "{out}");
    // Limits: read by anyone, set with the key only.
    let out = ok(&[
        "limits",
        "--tcp",
        &addr,
        "--key",
        k,
        "--max-angular-speed",
        "3",
    ]);
    assert!(
        out.contains("(set)") && out.contains("angular speed 3 rad/s"),
        "{out}"
    );
    let out = ok(&["limits", "--tcp", &addr]);
    assert!(
        out.contains("speed 1.5 m/s") && out.contains("angular speed 3 rad/s"),
        "{out}"
    );
    // The rolled-back program is signed and loads on the keyed device.
    let run = dir.path().join("run.csv");
    ok(&[
        "run",
        "--tcp",
        &addr,
        "--key",
        k,
        "--scene",
        &scene,
        "-o",
        run.to_str().unwrap(),
    ]);
}

/// Waits until the simulator's log has `count` lines containing `text`.
fn wait_for_log(log: &Path, text: &str, count: usize) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while std::time::Instant::now() < deadline {
        let n = std::fs::read_to_string(log)
            .unwrap_or_default()
            .matches(text)
            .count();
        if n >= count {
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    panic!("`{text}` not logged {count} times");
}

/// A real-time keyed simulator on TCP (and `extra` links) with the demo's program
/// pushed into slot 0 with the key.
struct KeyedSim {
    sim: Sim,
    key: PathBuf,
    log: PathBuf,
    scene: String,
}

impl KeyedSim {
    fn start(dir: &Path, extra: &[&str]) -> KeyedSim {
        let (program, scene) = demo(dir);
        let key = dir.join("device.key");
        std::fs::write(&key, [0x42u8; 32]).unwrap();
        let flash = dir.join("flash.img");
        let log = dir.join("sim.log");
        let k = key.to_str().unwrap();
        let mut args = vec!["--tcp", "127.0.0.1:0", "--key", k, "--flash"];
        args.push(flash.to_str().unwrap());
        args.extend_from_slice(extra);
        let sim = Sim::start_logging(&args, Some(&log));
        ok(&["push", &program, "--tcp", &sim.first_line, "--key", k]);
        KeyedSim {
            sim,
            key,
            log,
            scene,
        }
    }
}

/// `teachonce run` started in the background on `addr`.
fn background_run(addr: &str, key: &str, scene: &str, out: &Path) -> Child {
    Command::new(teachonce())
        .args(["run", "--tcp", addr, "--key", key, "--scene", scene, "-o"])
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// On a real-time keyed simulator: `kill -9` of `teachonce run` mid-motion stops the
/// arm by the device's watchdog within its stated time and distance (500 ms of
/// silence, then braking at the acceleration limits: at most 1.5 m/s / 50 m/s^2 =
/// 30 ms and 22.5 mm); Ctrl-C (SIGINT) of `teachonce run` stops it at once.
#[test]
fn the_arm_stops_when_the_host_is_killed_or_interrupted() {
    let dir = tempfile::tempdir().unwrap();
    let KeyedSim {
        sim,
        key,
        log,
        scene,
    } = KeyedSim::start(dir.path(), &[]);
    let k = key.to_str().unwrap();
    let addr = sim.first_line.clone();
    let out = dir.path().join("run.csv");
    let mut run = background_run(&addr, k, &scene, &out);
    wait_for_log(&log, "-> Running", 1);
    std::thread::sleep(std::time::Duration::from_millis(400));
    run.kill().unwrap();
    run.wait().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1000));
    let s = status_json(&addr, Some(&key));
    assert_eq!(
        (s["state"].as_str(), s["reason"].as_str()),
        (Some("stopped"), Some("watchdog")),
        "{s}"
    );
    let w = &s["watchdog"];
    let (silent, braking_ms, braking_mm) = (
        w["silent_ms"].as_u64().unwrap(),
        w["braking_ms"].as_u64().unwrap(),
        w["braking_mm"].as_u64().unwrap(),
    );
    println!(
        "watchdog: silent {silent} ms, braking {braking_ms} ms over {braking_mm} mm, stopped at {} s of run time",
        s["run_time_s"]
    );
    // 500 ms and the tick that notices; the rest is the scheduling of the simulator's
    // process on a loaded machine (CI runs the tests in parallel).
    assert!((500..=900).contains(&silent), "silent {silent} ms");
    assert!(
        braking_ms <= 31 && braking_mm <= 23,
        "{braking_ms} ms, {braking_mm} mm"
    );
    let run_time = s["run_time_s"].as_f64().unwrap();
    let duration = f64::from(s["slots"][0]["duration_s"].as_f64().unwrap() as f32);
    assert!(
        run_time > 0.4 && run_time < duration,
        "{run_time} of {duration} s"
    );
    std::thread::sleep(std::time::Duration::from_millis(300));
    assert_eq!(
        status_json(&addr, None)["tick"],
        s["tick"],
        "moved after the stop"
    );
    // Ctrl-C: `run` stops the arm and fails, saying so.
    let run = background_run(&addr, k, &scene, &out);
    wait_for_log(&log, "-> Running", 2);
    std::thread::sleep(std::time::Duration::from_millis(400));
    let status = Command::new("kill")
        .args(["-INT", &run.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let finished = run.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&finished.stderr);
    assert!(
        !finished.status.success() && err.contains("interrupted: the motion stopped"),
        "{err}"
    );
    let s = status_json(&addr, None);
    assert_eq!(
        (s["state"].as_str(), s["reason"].as_str()),
        (Some("stopped"), Some("host")),
        "{s}"
    );
    let run_time = s["run_time_s"].as_f64().unwrap();
    println!("Ctrl-C: stopped at {run_time} s of run time (SIGINT about 0.4 s after the start)");
    assert!(run_time > 0.3 && run_time < 3.0, "{run_time} s");
}

/// A keyed real-time simulator on TCP and a pty, and `teachonce run` of its slot 0
/// over TCP with the key, 300 ms into its motion.
struct StationRun {
    _sim: Sim,
    key: PathBuf,
    /// The TCP address (the run's link) and the pty (the second station's).
    addr: String,
    port: String,
    run: Child,
    /// The run's output file.
    out: PathBuf,
}

impl StationRun {
    fn start(dir: &Path) -> StationRun {
        let KeyedSim {
            sim,
            key,
            log,
            scene,
        } = KeyedSim::start(dir, &["--pty"]);
        let (addr, port) = (sim.first_line.clone(), sim.second_line.clone().unwrap());
        let out = dir.join("run.csv");
        let run = background_run(&addr, key.to_str().unwrap(), &scene, &out);
        wait_for_log(&log, "-> Running", 1);
        std::thread::sleep(std::time::Duration::from_millis(300));
        StationRun {
            _sim: sim,
            key,
            addr,
            port,
            run,
            out,
        }
    }
}

/// One device on two links: a run that one station started over TCP with the key is
/// stopped by another station on the serial line, without the key.
#[test]
fn a_second_station_stops_a_run_another_started() {
    let dir = tempfile::tempdir().unwrap();
    let StationRun {
        _sim,
        addr,
        port,
        run,
        ..
    } = StationRun::start(dir.path());
    let said = ok(&["stop", "--port", &port]);
    assert!(
        said.contains("stopped at t = ") && said.contains("braked to rest in"),
        "{said}"
    );
    let finished = run.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&finished.stderr);
    assert!(
        !finished.status.success()
            && err.contains("the motion stopped")
            && err.contains("stopped by the host"),
        "{err}"
    );
    // Pausing needs the key, over either link.
    let out = cli(&["pause", "--port", &port]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("only authenticated"));
    let s = status_json(&addr, None);
    assert_eq!(
        (s["state"].as_str(), s["reason"].as_str()),
        (Some("stopped"), Some("host")),
        "{s}"
    );
}

/// `teachonce pause` from a second station (with the key) slows the motion to rest
/// on its path and returns once it is at rest; the device stays there while paused;
/// `teachonce resume` goes on, and the run the first station follows ends done with
/// every row.
#[test]
fn a_second_station_pauses_and_resumes_a_run() {
    let dir = tempfile::tempdir().unwrap();
    let StationRun {
        _sim,
        key,
        addr,
        port,
        run,
        out,
    } = StationRun::start(dir.path());
    let k = key.to_str().unwrap();
    let said = ok(&["pause", "--port", &port, "--key", k]);
    assert!(said.contains("paused at t = "), "{said}");
    let held = status_json(&addr, None);
    std::thread::sleep(std::time::Duration::from_millis(300));
    let later = status_json(&addr, None);
    assert_eq!(held["state"].as_str(), Some("paused"), "{held}");
    assert_eq!(
        held["tick"], later["tick"],
        "moving while paused: {held} / {later}"
    );
    let said = ok(&["resume", "--port", &port, "--key", k]);
    assert!(said.contains("running at t = "), "{said}");
    let finished = run.wait_with_output().unwrap();
    assert!(
        finished.status.success(),
        "{}",
        String::from_utf8_lossy(&finished.stderr)
    );
    let s = status_json(&addr, None);
    assert_eq!(s["state"].as_str(), Some("done"), "{s}");
    let rows = std::fs::read_to_string(&out).unwrap();
    assert!(rows.lines().count() > 100, "{rows}");
}

/// `run` with every option but `--port` and `-o` as given, on `port`, into `out`.
fn run_into(port: &str, out: &Path, args: &[&str]) -> Output {
    let out = out.to_str().unwrap();
    cli(&[&["run", "--port", port, "-o", out][..], args].concat())
}

/// 20 % of the frames lost and 5 % doubled on the pty, both ways (no corruption:
/// issue 10's corrupted bytes are the forward error correction's part): `run`
/// fetches every telemetry row lost on the link again from the device's ring and
/// writes the same file as a loss-free run, byte for byte. On the fast clock the
/// device runs ahead of the host by as much as the host takes to answer, so the
/// rows are at 10 Hz here: the ring's 256 rows hold the whole motion, and what is
/// not fetched while streaming is fetched at the end (the promptness within the
/// ring's reach is `device_link`'s test on the bench's shared virtual clock).
#[test]
fn run_under_loss_fetches_lost_rows_again_and_writes_the_loss_free_file() {
    let dir = tempfile::tempdir().unwrap();
    let (program, scene) = demo(dir.path());
    let flash = dir.path().join("flash.img");
    let flash = flash.to_str().unwrap();
    let args = ["--slot", "1", "--scene", &scene, "--telemetry-rate", "10"];
    let clean = dir.path().join("clean.csv");
    {
        let sim = Sim::start(&["--pty", "--fast", "--flash", flash]);
        ok(&["push", &program, "--port", &sim.first_line, "--slot", "1"]);
        let out = run_into(&sim.first_line, &clean, &args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let clean = std::fs::read(&clean).unwrap();
    for seed in ["1", "2", "3"] {
        let sim = Sim::start(&[
            "--pty",
            "--fast",
            "--flash",
            flash,
            "--drop",
            "0.2",
            "--duplicate",
            "0.05",
            "--seed",
            seed,
        ]);
        let run = dir.path().join(format!("run-{seed}.csv"));
        let out = run_into(&sim.first_line, &run, &args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "seed {seed}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            stdout.contains("lost on the link and fetched again"),
            "{stdout}"
        );
        assert_eq!(std::fs::read(&run).unwrap(), clean, "seed {seed}: {stdout}");
        eprintln!("seed {seed}: {}", stdout.trim());
    }
}

/// The same for `run --behaviors` (T5 over the pty, 20 % of the frames lost and 5 %
/// doubled, rows at 5 Hz so that the ring holds the whole run on the fast clock):
/// EXEC.csv equals the host's dry run byte for byte. (The executive's events are
/// not fetched again: the printed decisions and the exit status may miss one lost
/// on the link, so only the rows are compared.)
#[test]
fn behaviors_run_under_loss_fetches_lost_rows_again() {
    let tasks = tasks();
    let flash = tasks.path("flash.img");
    let timeline = tasks.timeline(
        "timeline.json",
        &[
            (0.0, &["spoon", "object", "destination"]),
            (6.0, &["spoon", "object", "destination", "bowl"]),
        ],
    );
    let common = [
        "--behaviors",
        "stir,place",
        "--timeline",
        &timeline,
        "--telemetry-rate",
        "5",
    ];
    let host = tasks.path("host.csv");
    let stir = format!("stir={}", tasks.stir);
    let place = format!("place={}", tasks.place);
    let dry = cli(&[
        &[
            "run",
            "--dry-run",
            "--program",
            &stir,
            "--program",
            &place,
            "-o",
            &host,
        ][..],
        &common,
    ]
    .concat());
    assert!(
        dry.status.success(),
        "{}",
        String::from_utf8_lossy(&dry.stderr)
    );
    let sim = Sim::start(&[
        "--pty",
        "--fast",
        "--baud",
        "0",
        "--flash",
        &flash,
        "--drop",
        "0.2",
        "--duplicate",
        "0.05",
        "--seed",
        "4",
    ]);
    let port = sim.first_line.clone();
    push_behavior(&port, &tasks.stir, "0", "stir", "0");
    push_behavior(&port, &tasks.place, "1", "place", "0");
    let device = tasks.path("device.csv");
    let out = cli(&[&["run", "--port", &port, "-o", &device][..], &common].concat());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("telemetry rows are missing"), "{err}");
    assert_eq!(
        std::fs::read(&device).unwrap(),
        std::fs::read(&host).unwrap(),
        "{err}"
    );
}

/// A TCP proxy between one client and `target` (a serial link's COBS frames) that
/// loses everything the device sends for `outage` from its first telemetry row on
/// (a cable pulled out and put back); what the client sends always goes through.
fn deaf_proxy(target: String, outage: std::time::Duration) -> String {
    use std::io::{Read, Write};
    use teachonce_core::serial::{FrameAccumulator, MAX_FRAME};
    use teachonce_core::wire::{decode_datagram, Event, FromDevice};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    std::thread::spawn(move || {
        let (mut client, _) = listener.accept().unwrap();
        let mut device = std::net::TcpStream::connect(&target).unwrap();
        let mut back = device.try_clone().unwrap();
        let mut to_client = client.try_clone().unwrap();
        std::thread::spawn(move || {
            let mut frames: Box<FrameAccumulator<MAX_FRAME>> = Box::new(FrameAccumulator::new());
            let mut deaf_since = None;
            let mut buf = [0u8; 4096];
            while let Ok(n) = back.read(&mut buf) {
                if deaf_since.is_none() {
                    frames.feed_datagrams(&buf[..n], |d| {
                        let row = d.ok().map(decode_datagram::<FromDevice>);
                        if let Some(Ok(FromDevice::Event(Event::Telemetry(_)))) = row {
                            deaf_since = Some(std::time::Instant::now());
                        }
                    });
                }
                let deaf = deaf_since.is_some_and(|t| t.elapsed() < outage);
                if n == 0 || (!deaf && to_client.write_all(&buf[..n]).is_err()) {
                    break;
                }
            }
        });
        let mut buf = [0u8; 4096];
        while let Ok(n) = client.read(&mut buf) {
            if n == 0 || device.write_all(&buf[..n]).is_err() {
                break;
            }
        }
        let _ = device.shutdown(std::net::Shutdown::Both);
    });
    addr
}

/// The link to the host lost for 3 s from the first telemetry row of `run` over
/// TCP on (the fast clock runs the whole motion meanwhile): at 10 Hz the ring
/// holds every row, `run` fetches them all afterwards and writes the loss-free file byte for byte; at
/// 100 Hz the ring holds the last 256 of the 1,353 rows, and `run` fails in one
/// line naming how many rows are missing, writing nothing.
#[test]
fn an_outage_is_fetched_again_within_the_ring_and_reported_beyond() {
    let (dir, program, sim) = demo_on_sim(&["--tcp", "127.0.0.1:0", "--fast"]);
    let scene = dir.path().join("scene-cube-turned.json");
    let scene = scene.to_str().unwrap();
    let addr = sim.first_line.clone();
    ok(&["push", &program, "--tcp", &addr, "--slot", "1"]);
    let run_via = |tcp: &str, rate: &str, out: &Path| {
        let out = out.to_str().unwrap();
        cli(&[
            "run",
            "--tcp",
            tcp,
            "--slot",
            "1",
            "--scene",
            scene,
            "--telemetry-rate",
            rate,
            "-o",
            out,
        ])
    };
    let outage = || deaf_proxy(addr.clone(), std::time::Duration::from_secs(3));
    let clean = dir.path().join("clean.csv");
    assert!(run_via(&addr, "10", &clean).status.success());
    let within = dir.path().join("within.csv");
    let out = run_via(&outage(), "10", &within);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("lost on the link and fetched again"),
        "{stdout}"
    );
    assert_eq!(
        std::fs::read(&within).unwrap(),
        std::fs::read(&clean).unwrap()
    );
    let all = dir.path().join("all.csv");
    assert!(run_via(&addr, "100", &all).status.success());
    let rows = csv_table(&all).1.len();
    let beyond = dir.path().join("beyond.csv");
    let out = run_via(&outage(), "100", &beyond);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.lines().count() == 1,
        "{err}{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let counts: Vec<usize> = err
        .split(" telemetry rows are missing")
        .next()
        .and_then(|head| head.rsplit(": ").next())
        .map(|n_of_m| {
            n_of_m
                .split(" of ")
                .filter_map(|n| n.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    // Rows were lost, and the ring's last 256 were fetched again.
    let ring = teachonce_core::device::TELEMETRY_RING;
    assert!(
        counts.len() == 2 && counts[1] == rows && counts[0] > 0 && counts[0] <= rows - ring,
        "{err}"
    );
    assert!(!beyond.exists(), "{err}");
    eprintln!("{err}");
}
