//! How the `teachonce` binary treats its files (issue: host file handling): an
//! output that names an input, an output that is a FIFO or a device node, a
//! demonstration far larger than a program holds (by its size, or through a pipe
//! past the capacity, within a memory limit), and clocks that step by 1e-40 s
//! or jump by 1e30 s, and endless program, scene, timeline and key files, are each
//! refused with a one-line error, exit status 1, and
//! nothing written or replaced.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use teachonce_tests::binary::teachonce_bin;

fn teachonce(args: &[&Path]) -> (bool, String) {
    let out = Command::new(teachonce_bin())
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("cannot start teachonce");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (out.status.success(), stderr)
}

fn p(s: &str) -> &Path {
    Path::new(s)
}

/// The one-line error of a refused run.
fn refused(args: &[&Path]) -> String {
    let (ok, stderr) = teachonce(args);
    assert!(!ok, "accepted: {args:?}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(lines[0].starts_with("teachonce: error: ") && lines[0].contains("; fix: "));
    lines[0].to_string()
}

struct Files {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
}

impl Files {
    fn new() -> Self {
        let tmp = tempfile::tempdir().expect("temp dir");
        let dir = tmp.path().join("demo");
        let (ok, stderr) = teachonce(&[p("demo"), p("--out"), &dir]);
        assert!(ok, "{stderr}");
        Files { _tmp: tmp, dir }
    }
    fn at(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

#[test]
fn an_output_that_names_an_input_is_refused_and_the_input_kept() {
    let f = Files::new();
    let (demo, scene, program) = (
        f.at("demo.csv"),
        f.at("scene.json"),
        f.at("pick-place.teach"),
    );
    let before = fs::read(&demo).unwrap();
    let e = refused(&[p("learn"), &demo, p("--scene"), &scene, p("-o"), &demo]);
    assert!(e.contains("the output is also an input"), "{e}");
    assert_eq!(fs::read(&demo).unwrap(), before);
    // Through another path to the same file.
    let other = f.dir.join(".").join("scene.json");
    let e = refused(&[p("adapt"), &program, p("--scene"), &scene, p("-o"), &other]);
    assert!(e.contains("the output is also an input"), "{e}");
    let e = refused(&[p("plot"), &program, p("--scene"), &scene, p("-o"), &program]);
    assert!(e.contains("the output is also an input"), "{e}");
    assert!(fs::read(&program).unwrap().starts_with(b"TEACHONC"));
}

#[test]
fn outputs_that_are_not_regular_files_are_left_alone() {
    let f = Files::new();
    let (program, scene) = (f.at("pick-place.teach"), f.at("scene-moved.json"));
    let e = refused(&[
        p("adapt"),
        &program,
        p("--scene"),
        &scene,
        p("-o"),
        p("/dev/null"),
    ]);
    assert!(e.contains("/dev/null: not a regular file"), "{e}");
    let fifo = f.at("fifo");
    if Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        let e = refused(&[p("adapt"), &program, p("--scene"), &scene, p("-o"), &fifo]);
        assert!(e.contains("not a regular file"), "{e}");
        use std::os::unix::fs::FileTypeExt;
        assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
    }
}

#[test]
fn a_demonstration_larger_than_a_program_holds_is_refused_before_reading() {
    let f = Files::new();
    let big = f.at("big.csv");
    let file = fs::File::create(&big).unwrap();
    // Sparse: the size is what is checked, before anything is read.
    file.set_len(2 << 30).unwrap();
    let out = f.at("big.teach");
    let e = refused(&[
        p("learn"),
        &big,
        p("--scene"),
        &f.at("scene.json"),
        p("-o"),
        &out,
    ]);
    assert!(
        e.contains("big.csv: at least 2147483648 bytes, more than any demonstration"),
        "{e}"
    );
    assert!(!out.exists());
}

/// A pipe says nothing of its size: 200 MiB of CSV rows through a FIFO are
/// refused once past the capacity, under a 400 MiB address-space limit (reading
/// it whole aborted there), in one line.
#[test]
fn a_demonstration_through_a_pipe_is_refused_past_the_capacity_within_a_memory_limit() {
    use std::io::Write;
    let f = Files::new();
    let fifo = f.at("demo.fifo");
    let made = Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        eprintln!("no mkfifo here: skipped");
        return;
    }
    let writer = {
        let fifo = fifo.clone();
        std::thread::spawn(move || {
            let Ok(mut w) = fs::OpenOptions::new().write(true).open(&fifo) else {
                return;
            };
            let _ = w.write_all(b"t,x,y,z,qw,qx,qy,qz\n");
            let row = "0.001,0.1,0.2,0.3,1,0,0,0\n".repeat(4096);
            for _ in 0..(200 << 20) / row.len() {
                if w.write_all(row.as_bytes()).is_err() {
                    return;
                }
            }
        })
    };
    let bin = teachonce_bin();
    let out = Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 409600; exec \"$0\" learn \"$1\" --scene \"$2\" -o \"$3\"")
        .arg(bin)
        .arg(&fifo)
        .arg(f.at("scene.json"))
        .arg(f.at("piped.teach"))
        .output()
        .unwrap();
    drop(writer);
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(
        e.contains("demo.fifo: at least 67108865 bytes, more than any demonstration")
            && e.lines().count() == 1,
        "{e}"
    );
}

/// `/dev/zero` (endless, and its size says nothing) as a program, a scene, a timeline
/// or a key: a one-line error naming the bound, read within a 400 MiB address space
/// (it grew to 4.2 GB before the files were read with a bound).
#[test]
fn endless_program_scene_timeline_and_key_files_are_refused_within_a_memory_limit() {
    let f = Files::new();
    let zero = p("/dev/zero");
    let program = f.at("pick-place.teach");
    let scene = f.at("scene.json");
    let out = f.at("out.csv");
    let named = PathBuf::from(format!("a={}", program.display()));
    for (args, said) in [
        (
            vec![p("adapt"), zero, p("--scene"), &scene, p("-o"), &out],
            "/dev/zero: at least 67108865 bytes, more than any teachonce program",
        ),
        (
            vec![p("adapt"), &program, p("--scene"), zero, p("-o"), &out],
            "/dev/zero: at least 1048577 bytes, more than any scene",
        ),
        (
            vec![
                p("run"),
                p("--dry-run"),
                p("--behaviors"),
                p("a"),
                p("--program"),
                &named,
                p("--timeline"),
                zero,
                p("-o"),
                &out,
            ],
            "/dev/zero: at least 5242881 bytes, more than any timeline",
        ),
        (
            vec![p("status"), p("--tcp"), p("127.0.0.1:9"), p("--key"), zero],
            "/dev/zero: the key is at least 65 bytes",
        ),
    ] {
        let run = Command::new("sh")
            .arg("-c")
            .arg("ulimit -v 409600; exec \"$0\" \"$@\"")
            .arg(teachonce_bin())
            .args(&args)
            .env_remove("RUST_BACKTRACE")
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(1), "{args:?}: {e}");
        assert!(e.contains(said) && e.lines().count() == 1, "{args:?}: {e}");
        assert!(!out.exists());
    }
}

#[test]
fn clocks_that_step_too_little_or_jump_too_far_are_refused_naming_the_line() {
    let f = Files::new();
    let text = fs::read_to_string(f.at("demo.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let header = lines.iter().position(|l| l.starts_with("t,")).unwrap();
    let with_times = |time: &dyn Fn(usize, f64) -> f64| -> String {
        let mut out: Vec<String> = lines[..=header].iter().map(ToString::to_string).collect();
        for (k, l) in lines[header + 1..].iter().enumerate() {
            let (t, rest) = l.split_once(',').unwrap();
            out.push(format!("{:e},{rest}", time(k, t.parse().unwrap())));
        }
        out.join("\n") + "\n"
    };
    let rows = lines.len() - header - 1;
    let cases: [(&str, String, usize); 2] = [
        // Every sample 1e-40 s after the one before: distinct, but no recorder.
        ("tiny", with_times(&|k, _| k as f64 * 1e-40), header + 3),
        // The last sample 1e30 s late: a clock jump, not a pause.
        (
            "jump",
            with_times(&|k, t| if k + 1 == rows { t + 1e30 } else { t }),
            lines.len(),
        ),
    ];
    for (name, text, line) in cases {
        let demo = f.at(&format!("{name}.csv"));
        fs::write(&demo, text).unwrap();
        let out = f.at(&format!("{name}.teach"));
        let e = refused(&[
            p("learn"),
            &demo,
            p("--scene"),
            &f.at("scene.json"),
            p("-o"),
            &out,
        ]);
        assert!(
            e.contains(&format!("{name}.csv:{line}: ")),
            "{name}: line {line}: {e}"
        );
        assert!(e.contains("outside 0.0001 to 3600 s"), "{name}: {e}");
        assert!(!out.exists());
    }
}

/// A reader that closes the pipe (`teachonce inspect p.teach | head -1`) ends the
/// tool quietly: no panic, no backtrace, the shell's status for SIGPIPE (141).
#[test]
fn a_closed_stdout_ends_the_tool_quietly() {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    let f = Files::new();
    // 200 adaptations print about 96 KB: more than a pipe holds, so the tool is
    // still printing when the reader goes.
    let scene = f.at("scene-moved.json");
    let mut args = vec![p("inspect"), &f.at("pick-place.teach")]
        .into_iter()
        .map(Path::to_path_buf)
        .collect::<Vec<_>>();
    for _ in 0..200 {
        args.push(PathBuf::from("--scene"));
        args.push(scene.clone());
    }
    let mut child = Command::new(teachonce_bin())
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start teachonce");
    let mut first = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut first)
        .expect("first line");
    assert!(first.contains("pick-place.teach"), "{first}");
    let out = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(141), "{stderr}");
}
