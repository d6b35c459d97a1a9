//! Behaviors as the device executes them: [`compute_behaviors_run`] is the device's
//! tick loop on the host (the executive's `Conductor`, the same core code; the pty
//! tests in firmware-sim check the device's telemetry equals it). Properties over
//! random timelines of objects appearing and disappearing, on the real setpoints at
//! every control tick: one behavior on the arm at a time, no segment entered without
//! its objects, the gripper never changes hands while closed, every behavior whose
//! objects are all present in the end finishes, and no setpoint jumps (every step
//! within the speed limit, through pauses, stops, approaches and hand-overs).
//! And the exit rule of `teachonce run --behaviors --dry-run`.

use std::path::Path;
use std::sync::OnceLock;

use proptest::prelude::*;
use teachonce::behaviors::{
    compute_behaviors_run, unfinished, BehaviorRequest, BehaviorsRun, PushedBehavior, RunSettings,
};
use teachonce::convert::{demo_samples, scene_objects};
use teachonce::format::program_file::{empty_program, HostProgram};
use teachonce::generate::series::{generate, Series};
use teachonce_core::behavior::{Descriptor, EventKind, GraspConfig, GripTracker};
use teachonce_core::wire::{Limits, SceneUpdate, WireObject};
use teachonce_core::{learn, AdaptConfig, LearnConfig, SceneObject};
use teachonce_tests::binary::teachonce_bin;
use teachonce_tests::name;

const KINDS: [&str; 4] = ["spoon", "bowl", "object", "destination"];
const RATE: u32 = 1000;

struct Task {
    name: &'static str,
    program: Box<HostProgram>,
    objects: Vec<SceneObject>,
    start: teachonce_core::Pose,
}

fn learned(series: Series, label: &'static str) -> Task {
    let generated = generate(series, 1, 0);
    let demo = demo_samples(&generated.demo);
    let objects = scene_objects(Path::new("synth"), &generated.scene).expect("synth scene");
    let mut program = empty_program();
    learn(&demo, &objects, &LearnConfig::default(), &mut program).expect("learns");
    program.set_has_gripper(generated.demo.has_gripper);
    let start = demo.first().expect("samples").pose;
    Task {
        name: label,
        program,
        objects,
        start,
    }
}

fn tasks() -> &'static [Task; 2] {
    static TASKS: OnceLock<[Task; 2]> = OnceLock::new();
    TASKS.get_or_init(|| [learned(Series::T5, "stir"), learned(Series::T4, "place")])
}

/// The wire scene of the `kinds` present (the synthetic spoon's radius covering
/// its handle, as in the pty tests).
fn scene(kinds: &[&str]) -> SceneUpdate {
    let all = tasks();
    let objects = kinds
        .iter()
        .map(|kind| {
            let o = all
                .iter()
                .flat_map(|t| &t.objects)
                .find(|o| o.kind.as_str() == *kind)
                .expect("a demonstrated object of the kind");
            let radius = if *kind == "spoon" { 0.15 } else { o.radius };
            WireObject {
                name: o.name.clone(),
                kind: o.kind.clone(),
                pose: o.pose,
                radius,
            }
        })
        .collect();
    SceneUpdate {
        tool: all[0].start,
        objects,
    }
}

fn settings() -> RunSettings {
    RunSettings {
        limits: Limits::default(),
        rate_hz: RATE,
        every: 1,
        config: AdaptConfig::default(),
        max_ticks: 400 * RATE,
    }
}

fn run(timeline: &[(f32, Vec<&str>)], requests: &[BehaviorRequest]) -> BehaviorsRun {
    let behaviors: Vec<PushedBehavior<'_>> = tasks()
        .iter()
        .map(|t| PushedBehavior {
            name: name(t.name),
            priority: 0,
            program: &t.program,
        })
        .collect();
    let timeline: Vec<(f32, SceneUpdate)> = timeline.iter().map(|(t, k)| (*t, scene(k))).collect();
    compute_behaviors_run(&behaviors, requests, &timeline, &settings()).expect("the run")
}

/// Per kind, the times its presence flips (present at 0); at most 4 changes of
/// the scene after t = 0 (what a device schedules).
#[derive(Clone, Debug)]
struct Case {
    toggles: Vec<(f32, usize)>,
    requests: Vec<(f32, u8)>,
}

fn arb_case() -> impl Strategy<Value = Case> {
    let toggles = prop::collection::vec((0.5f32..40.0, 0..KINDS.len()), 0..=4);
    let requests = prop::collection::vec((0.0f32..10.0, 0u8..3), 2);
    (toggles, requests).prop_map(|(mut toggles, requests)| {
        toggles.sort_by(|a, b| a.0.total_cmp(&b.0));
        toggles.dedup_by(|a, b| a.0 == b.0);
        Case { toggles, requests }
    })
}

impl Case {
    fn present_after(&self, changes: usize) -> Vec<&'static str> {
        KINDS
            .iter()
            .enumerate()
            .filter(|(k, _)| {
                self.toggles
                    .iter()
                    .take(changes)
                    .filter(|(_, kind)| kind == k)
                    .count()
                    % 2
                    == 0
            })
            .map(|(_, kind)| *kind)
            .collect()
    }

    fn timeline(&self) -> Vec<(f32, Vec<&'static str>)> {
        let mut out = vec![(0.0, self.present_after(0))];
        for (i, (t, _)) in self.toggles.iter().enumerate() {
            out.push((*t, self.present_after(i + 1)));
        }
        out
    }

    fn requests(&self) -> Vec<BehaviorRequest> {
        self.requests
            .iter()
            .enumerate()
            .map(|(b, &(at, p))| BehaviorRequest {
                behavior: b,
                priority: Some(p),
                at,
            })
            .collect()
    }
}

fn kinds_at<'a>(timeline: &'a [(f32, Vec<&'static str>)], t: f32) -> &'a [&'static str] {
    timeline
        .iter()
        .rev()
        .find(|(from, _)| *from <= t)
        .map_or(&[][..], |(_, k)| k.as_slice())
}

fn descriptor(task: &Task) -> Descriptor<16, 128> {
    Descriptor::of(name(task.name), &*task.program, &GraspConfig::default()).expect("descriptor")
}

fn entered(kind: &EventKind) -> bool {
    matches!(
        kind,
        EventKind::Started | EventKind::Entered | EventKind::Resumed
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn device_execution_properties_over_random_timelines(case in arb_case()) {
        let timeline = case.timeline();
        let r = run(&timeline, &case.requests());
        let limit = f64::from(Limits::default().max_speed);
        // No jumps: every step within the speed limit, held stretches included.
        for w in r.rows.windows(2) {
            let dt = f64::from(w[1].tick - w[0].tick) / f64::from(RATE);
            let (a, b) = (w[0].setpoint.pose.position, w[1].setpoint.pose.position);
            let d = (0..3).map(|i| f64::from(b[i] - a[i]).powi(2)).sum::<f64>().sqrt();
            prop_assert!(d <= limit * 1.01 * dt + 1e-6, "{} m in {} s at tick {}", d, dt, w[0].tick);
        }
        // One behavior on the arm: every row belongs to the behavior that entered a
        // segment last.
        let mut holder = None;
        let mut events = r.events.iter().peekable();
        for row in &r.rows {
            while let Some(e) = events.next_if(|e| f64::from(e.t) <= f64::from(row.setpoint.t) + 1e-6) {
                if entered(&e.kind) {
                    holder = Some(e.behavior.clone());
                }
            }
            prop_assert_eq!(holder.as_ref(), Some(&row.behavior), "row at {}", row.setpoint.t);
        }
        // The gripper changes hands open only (both behaviors use it), read as the
        // simulated gripper reads it (learning's grasp hysteresis).
        if let Some(first) = r.rows.first() {
            let mut grip = GripTracker::new(&GraspConfig::default(), first.setpoint.gripper);
            for w in r.rows.windows(2) {
                grip.step(w[0].setpoint.gripper);
                prop_assert!(w[0].behavior == w[1].behavior || !grip.is_closed(),
                    "{} gave the arm to {} holding (gripper {})", w[0].behavior, w[1].behavior,
                    w[0].setpoint.gripper);
            }
        }
        // No segment entered without its objects (in the scene, or in its gripper).
        let ds: Vec<_> = tasks().iter().map(descriptor).collect();
        for e in r.events.iter().filter(|e| entered(&e.kind)) {
            let d = ds.iter().find(|d| d.name == e.behavior).unwrap();
            let present = kinds_at(&timeline, e.t);
            for frame in &d.machine.states[usize::from(e.segment)].condition.frames {
                let kind = d.resources.need(*frame).unwrap().kind.as_str();
                let in_hand = e.segment > 0 && d.resources.held_after(e.segment - 1) == Some(*frame);
                prop_assert!(in_hand || present.contains(&kind),
                    "{} entered segment {} at {} without `{}`", e.behavior, e.segment, e.t, kind);
            }
        }
        // Liveness: with every object present in the end, both finish.
        let requested = [name("stir"), name("place")];
        let waiting = unfinished(&requested, &r.events);
        if timeline.last().unwrap().1.len() == KINDS.len() {
            prop_assert!(waiting.is_empty(), "unfinished with every object present: {:?}", waiting);
        }
        for (who, reason) in &waiting {
            prop_assert!(reason.is_some(), "{} unfinished without a reason", who);
        }
    }
}

/// `run --dry-run` ends with status 1 when a behavior cannot go on, saying which
/// waits for what: the bowl never comes, stir waits holding the spoon, place is
/// refused the gripper.
#[test]
fn a_run_that_cannot_finish_says_who_waits_for_what() {
    let dir = tempfile::tempdir().unwrap();
    let mut programs = Vec::new();
    for t in tasks() {
        let path = dir.path().join(format!("{}.json", t.name));
        let notes = teachonce::format::program_file::ProgramNotes::default();
        let bytes = teachonce::format::program_file::program_bytes(&t.program, &notes).unwrap();
        std::fs::write(&path, bytes).unwrap();
        programs.push(format!("{}={}", t.name, path.display()));
    }
    let scene = scene(&["spoon", "object", "destination"]);
    let objects: Vec<serde_json::Value> = scene
        .objects
        .iter()
        .map(|o| {
            serde_json::json!({
                "name": o.name.as_str(), "kind": o.kind.as_str(),
                "position": o.pose.position, "orientation_wxyz": o.pose.orientation,
                "radius": o.radius,
            })
        })
        .collect();
    let start = tasks()[0].start;
    let timeline = serde_json::json!([{"t": 0, "scene": {
        "start": {"position": start.position, "orientation_wxyz": start.orientation},
        "objects": objects,
    }}]);
    let tl = dir.path().join("tl.json");
    std::fs::write(&tl, timeline.to_string()).unwrap();
    let out = dir.path().join("exec.csv");
    let run = std::process::Command::new(teachonce_bin())
        .args([
            "run",
            "--dry-run",
            "--behaviors",
            "stir,place",
            "--timeline",
        ])
        .arg(&tl)
        .args(["--program", &programs[0], "--program", &programs[1], "-o"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{err}");
    assert!(
        err.contains("`stir` cannot go on: waiting for `bowl`"),
        "{err}"
    );
    assert!(
        err.contains("`place` cannot go on: gripper held by `stir`"),
        "{err}"
    );
    // It waits at the transfer to the bowl.
    let stir = descriptor(&tasks()[0]);
    let bowl = stir
        .resources
        .objects
        .iter()
        .find(|n| n.kind.as_str() == "bowl")
        .unwrap();
    let transfer = stir
        .machine
        .states
        .iter()
        .position(|s| s.condition.frames.contains(&bowl.frame))
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    let pause = format!("stir  segment {transfer}: paused: waiting for `bowl`");
    assert!(stdout.contains(&pause), "{stdout}");
    assert!(std::fs::read_to_string(&out).unwrap().lines().count() > 1);
}

/// The bowl taken away while stir stirs in it and brought back 3 s later: the
/// motion comes to rest within the time scaler's look-ahead window (32 samples of
/// 10 ms at the demonstrated speed or slower), the gripper keeps its opening (no
/// release), nothing moves while the bowl is away, and stir resumes the segment
/// from the sample at which the bowl was lost (an approach takes the arm back
/// there) and finishes.
#[test]
fn a_lost_object_stops_the_segment_gripper_unchanged_and_it_resumes_where_it_was_lost() {
    let all = vec!["spoon", "bowl", "object", "destination"];
    let without_bowl = vec!["spoon", "object", "destination"];
    let (lost, back) = (11.0, 14.0);
    let timeline = [(0.0, all.clone()), (lost, without_bowl), (back, all)];
    let r = run(
        &timeline,
        &[BehaviorRequest {
            behavior: 0,
            priority: None,
            at: 0.0,
        }],
    );
    let stop = r
        .events
        .iter()
        .find(|e| matches!(e.kind, EventKind::Stopped { .. }))
        .expect("a stop");
    assert_eq!(stop.kind, EventKind::Stopped { lost: name("bowl") });
    assert_eq!(stop.t, lost);
    let d = descriptor(&tasks()[0]);
    let bowl = d
        .resources
        .objects
        .iter()
        .find(|n| n.kind.as_str() == "bowl")
        .unwrap();
    assert!(d.machine.states[usize::from(stop.segment)]
        .condition
        .frames
        .contains(&bowl.frame));
    let at_loss = r
        .rows
        .iter()
        .rev()
        .find(|row| row.setpoint.t < lost)
        .unwrap();
    let stopping: Vec<_> = r
        .rows
        .iter()
        .filter(|row| row.setpoint.t >= lost && row.setpoint.t < back)
        .collect();
    let last = stopping.last().expect("a deceleration");
    assert!(
        last.setpoint.t - lost < 0.32,
        "stopped after {} s",
        last.setpoint.t - lost
    );
    for row in &stopping {
        assert_eq!(row.setpoint.gripper, at_loss.setpoint.gripper);
    }
    let end = &stopping[stopping.len().saturating_sub(2)..];
    let rest = (0..3)
        .map(|i| {
            (end[end.len() - 1].setpoint.pose.position[i] - end[0].setpoint.pose.position[i]).abs()
        })
        .fold(0.0f32, f32::max);
    assert!(rest < 1e-4, "not at rest: {rest} m in the last tick");
    let gap = |row: &teachonce::behaviors::ExecutedRow| {
        (0..3)
            .map(|i| (row.setpoint.pose.position[i] - at_loss.setpoint.pose.position[i]).powi(2))
            .sum::<f32>()
            .sqrt()
    };
    let back_there = r
        .rows
        .iter()
        .filter(|row| row.setpoint.t >= back)
        .map(gap)
        .fold(f32::INFINITY, f32::min);
    assert!(
        back_there < 0.005,
        "{back_there} m from where the bowl was lost"
    );
    assert!(r
        .events
        .iter()
        .any(|e| e.t >= back && e.kind == EventKind::Resumed));
    assert!(unfinished(&[name("stir")], &r.events).is_empty());
}

/// Linear (m/s) and angular (rad/s) speed below which the arm counts as at rest.
const REST_SPEED: (f64, f64) = (0.005, 0.05);

/// Linear (m/s) and angular (rad/s) speed from `a` to `b`.
fn speed(a: &(f64, teachonce_core::Pose), b: &(f64, teachonce_core::Pose)) -> (f64, f64) {
    let dt = (b.0 - a.0).max(1e-9);
    let d = (0..3)
        .map(|i| f64::from(b.1.position[i] - a.1.position[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    let dot = (0..4)
        .map(|i| f64::from(a.1.orientation[i]) * f64::from(b.1.orientation[i]))
        .sum::<f64>()
        .abs()
        .min(1.0);
    (d / dt, 2.0 * dot.acos() / dt)
}

/// Whether the motion from `a` to `b` is faster than [`REST_SPEED`].
fn moves(a: &(f64, teachonce_core::Pose), b: &(f64, teachonce_core::Pose)) -> bool {
    let (v, w) = speed(a, b);
    v > REST_SPEED.0 || w > REST_SPEED.1
}

/// The sample of `samples` nearest time `t`.
fn nearest(samples: &[(f64, teachonce_core::Pose)], t: f64) -> (f64, teachonce_core::Pose) {
    *samples
        .iter()
        .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
        .unwrap()
}

/// Seconds over which speeds are averaged to find rests (a recorder's repeated
/// samples are no rest).
const REST_WINDOW: f64 = 0.05;

/// How often a motion sampled at `(t, pose)` comes to rest between moving: the
/// stretches below [`REST_SPEED`] (averaged over [`REST_WINDOW`]) with motion before
/// and after them.
fn rests(samples: &[(f64, teachonce_core::Pose)]) -> usize {
    let mut spaced: Vec<(f64, teachonce_core::Pose)> = Vec::new();
    for s in samples {
        if spaced.last().is_none_or(|l| s.0 >= l.0 + REST_WINDOW) {
            spaced.push(*s);
        }
    }
    let moving: Vec<bool> = spaced.windows(2).map(|w| moves(&w[0], &w[1])).collect();
    let first = moving.iter().position(|m| *m);
    let last = moving.iter().rposition(|m| *m);
    match (first, last) {
        (Some(first), Some(last)) => moving[first..=last]
            .windows(2)
            .filter(|w| w[0] && !w[1])
            .count(),
        _ => 0,
    }
}

/// `run --behaviors stir,place` with every object present from the start: the arm
/// goes through the segment boundaries without stopping where the demonstrations did
/// not stop (it rests where they did, and once between the two behaviors), and the
/// run takes at most 1.03 x the demonstrations' durations together.
#[test]
fn behaviors_flow_through_segment_boundaries() {
    let timeline = [(0.0, KINDS.to_vec())];
    let requests: Vec<BehaviorRequest> = (0..2)
        .map(|behavior| BehaviorRequest {
            behavior,
            priority: None,
            at: 0.0,
        })
        .collect();
    let r = run(&timeline, &requests);
    assert!(unfinished(&[name("stir"), name("place")], &r.events).is_empty());
    // The arm holds its last setpoint on ticks without one (the speed over such a
    // gap is the average over it).
    let stream: Vec<_> = r
        .rows
        .iter()
        .map(|row| (f64::from(row.tick) / f64::from(RATE), row.setpoint.pose))
        .collect();
    let (mut demo_rests, mut demo_seconds) = (0, 0.0);
    let (mut boundaries, mut demonstrated_rests) = (0, 0);
    // Boundaries at which the run rests and the demonstration does not.
    let mut needless = Vec::new();
    // The least ratio of the run's slowest linear speed at a boundary to the
    // demonstration's.
    let mut worst = f64::INFINITY;
    for (series, task) in [Series::T5, Series::T4].into_iter().zip(tasks()) {
        let demo = demo_samples(&generate(series, 1, 0).demo);
        let samples: Vec<_> = demo.iter().map(|s| (f64::from(s.t), s.pose)).collect();
        demo_rests += rests(&samples);
        demo_seconds += samples.last().unwrap().0 - samples[0].0;
        // At every segment boundary the arm moves unless the demonstration rests
        // there (the boundary sample's time on the demonstrated clock).
        let d = descriptor(task);
        let rows: Vec<_> = stream
            .iter()
            .zip(&r.rows)
            .filter(|(_, row)| row.behavior.as_str() == task.name)
            .collect();
        for segment in 1..d.machine.states.len() {
            boundaries += 1;
            let sample = d.machine.states[segment].action.first as usize - 1;
            let t = f64::from(task.program.samples()[sample].sample.t);
            let demo_speed = speed(
                &nearest(&samples, t - REST_WINDOW),
                &nearest(&samples, t + REST_WINDOW),
            );
            let demo_rests_there = demo_speed.0 <= REST_SPEED.0 && demo_speed.1 <= REST_SPEED.1;
            demonstrated_rests += usize::from(demo_rests_there);
            let crossing = rows
                .windows(2)
                .position(|w| {
                    usize::from(w[1].1.setpoint.segment) == segment
                        && usize::from(w[0].1.setpoint.segment) == segment - 1
                })
                .unwrap_or_else(|| panic!("{} never crosses into segment {segment}", task.name));
            // The slowest speed within the window about the boundary, run against
            // demonstration (each from consecutive samples): under half of it is
            // coming to rest for the boundary (a scaler's stop and start cross it
            // at about one tick's acceleration).
            let at = rows[crossing].0 .0;
            let slowest = |samples: &[(f64, teachonce_core::Pose)], at: f64| {
                samples
                    .windows(2)
                    .filter(|w| (w[0].0 - at).abs() <= REST_WINDOW)
                    .map(|w| speed(&w[0], &w[1]))
                    .fold((f64::INFINITY, f64::INFINITY), |m, v| {
                        (m.0.min(v.0), m.1.min(v.1))
                    })
            };
            let (run_slowest, demo_slowest) = (slowest(&stream, at), slowest(&samples, t));
            worst = worst.min(run_slowest.0 / demo_slowest.0);
            let rests_there = (demo_speed.0 > REST_SPEED.0 && run_slowest.0 < 0.5 * demo_slowest.0)
                || (demo_speed.0 <= REST_SPEED.0 && run_slowest.1 < 0.5 * demo_slowest.1);
            if rests_there && !demo_rests_there {
                needless.push(format!(
                    "{} segment {segment} at {:.3} s",
                    task.name, rows[crossing].0 .0
                ));
            }
        }
    }
    let run_rests = rests(&stream);
    let first = r.rows.first().unwrap().tick;
    let last = r.rows.last().unwrap().tick;
    let seconds = f64::from(last - first) / f64::from(RATE);
    eprintln!(
        "{boundaries} segment boundaries, {demonstrated_rests} with the demonstration at rest, {} with the run slowed to under half the demonstration's speed (its slowest speed there at least x{worst:.2} the demonstration's); rests: run {run_rests}, demonstrations {demo_rests}; {seconds:.3} s, demonstrations {demo_seconds:.3} s (x{:.4})",
        needless.len(),
        seconds / demo_seconds
    );
    assert!(
        needless.is_empty(),
        "at rest where the demonstration moves: {needless:?}"
    );
    assert!(run_rests <= demo_rests + 1, "{run_rests} rests");
    assert!(seconds <= 1.03 * demo_seconds, "{seconds} s");
}
