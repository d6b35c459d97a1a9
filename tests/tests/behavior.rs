//! Behaviors (Sec. III-D): resources and the Mealy machine of learned programs,
//! matching in crowded scenes, the executive on scripted scene timelines (the T5
//! story, the spoon arriving late, preemption), properties over random timelines, and
//! selection.

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::OnceLock;

use proptest::prelude::*;
use teachonce::convert::{demo_samples, scene_objects};
use teachonce::format::program_file::{empty_program, HostProgram};
use teachonce::generate::series::{generate, Series};
use teachonce_core::behavior::{
    contradictory, match_objects, rank, ArmStatus, Decision, Descriptor, Entry, Event, EventKind,
    Executive, GraspConfig, MatchConfig, Phase, Progress, Reason, Rule, Standing,
};
use teachonce_core::{learn, Error, LearnConfig, SceneObject, SegmentKind};
use teachonce_tests::{name, object, pose, sample, Q_DOWN};

const M: usize = 8;
const S: usize = 32;
type Desc = Descriptor<M, S>;
type Exec = Executive<8, M, S, 512>;

/// A learned program and the objects of its demonstration.
struct Learned {
    program: Box<HostProgram>,
    objects: Vec<SceneObject>,
}

/// Demonstration `index` of `series` (seed `seed`), learned.
fn learn_series(series: Series, seed: u64, index: usize) -> Learned {
    let generated = generate(series, seed, index);
    let demo = demo_samples(&generated.demo);
    let objects = scene_objects(Path::new("synth"), &generated.scene).expect("synth scene");
    let mut program = empty_program();
    learn(&demo, &objects, &LearnConfig::default(), &mut program).expect("learns");
    program.set_has_gripper(generated.demo.has_gripper);
    Learned { program, objects }
}

/// A reach without the gripper: settle, over to a `mark` on the table, dwell, back.
fn learn_reach() -> Learned {
    let start = [0.30, 0.0, 0.45];
    let mark = [0.50, 0.25, 0.05];
    let mut demo = Vec::new();
    let mut push = |p: [f32; 3]| {
        let t = demo.len() as f32 * 0.01;
        demo.push(sample(t, p, Q_DOWN, 0.08));
    };
    let lerp = |a: [f32; 3], b: [f32; 3], s: f32| {
        let w = s * s * (3.0 - 2.0 * s);
        [0, 1, 2].map(|i| a[i] + w * (b[i] - a[i]))
    };
    for j in 0..60 {
        push(lerp(start, start, j as f32 / 60.0));
    }
    for j in 0..=150 {
        push(lerp(start, mark, j as f32 / 150.0));
    }
    for _ in 0..80 {
        push(mark);
    }
    for j in 0..=150 {
        push(lerp(mark, start, j as f32 / 150.0));
    }
    let objects = vec![object("mark", "mark", [0.50, 0.25, 0.0], Q_DOWN, 0.03)];
    let mut program = empty_program();
    learn(&demo, &objects, &LearnConfig::default(), &mut program).expect("learns");
    Learned { program, objects }
}

struct Library {
    stir: Learned,
    place: Learned,
    reach: Learned,
}

fn library() -> &'static Library {
    static LIBRARY: OnceLock<Library> = OnceLock::new();
    LIBRARY.get_or_init(|| Library {
        stir: learn_series(Series::T5, 1, 0),
        place: learn_series(Series::T4, 1, 0),
        reach: learn_reach(),
    })
}

fn descriptor(label: &str, learned: &Learned) -> Desc {
    Desc::of(name(label), &*learned.program, &GraspConfig::default()).expect("descriptor")
}

fn stir() -> Desc {
    descriptor("stir", &library().stir)
}

fn place() -> Desc {
    descriptor("place", &library().place)
}

fn reach() -> Desc {
    descriptor("reach", &library().reach)
}

/// The demonstration's object of `kind` (from any of the library's scenes).
fn demo_object(kind: &str) -> SceneObject {
    let lib = library();
    [&lib.stir, &lib.place, &lib.reach]
        .iter()
        .flat_map(|l| l.objects.iter())
        .find(|o| o.kind.as_str() == kind)
        .cloned()
        .expect("a demonstrated object of that kind")
}

fn scene_of(kinds: &[&str]) -> Vec<SceneObject> {
    kinds.iter().map(|k| demo_object(k)).collect()
}

// ---------------------------------------------------------------------------
// Resources and machine.

#[test]
fn resources_hold_the_object_from_the_grasp_to_the_release() {
    for (learned, held_kind) in [(&library().stir, "spoon"), (&library().place, "object")] {
        let program = &*learned.program;
        let d = descriptor("x", learned);
        assert!(d.resources.gripper);
        let kinds: Vec<&str> = d
            .resources
            .objects
            .iter()
            .map(|n| n.kind.as_str())
            .collect();
        let frame_kinds: Vec<&str> = program.frames()[1..]
            .iter()
            .map(|f| f.kind.as_str())
            .collect();
        assert_eq!(kinds, frame_kinds);
        assert_eq!(d.resources.holds.len(), 1, "one grasp and one release");
        let hold = d.resources.holds[0];
        assert_eq!(
            d.resources.need(hold.frame).unwrap().kind.as_str(),
            held_kind
        );
        let release = hold.release.expect("released");
        // The grasp lies in an object segment of the held frame, the release later.
        let seg = |k: u16| program.segments()[usize::from(k)];
        assert_eq!(
            seg(hold.grasp).kind,
            SegmentKind::Object { frame: hold.frame }
        );
        assert!(release > hold.grasp);
        // The gripper is open before the grasp sample and closed (well below open)
        // from it to the release sample, open again after.
        let g = |j: u32| program.samples()[j as usize].sample.gripper;
        let open = g(0);
        assert!(g(hold.grasp_sample.saturating_sub(1)) > open - 0.01);
        let release_sample = hold.release_sample.unwrap();
        assert!((seg(hold.grasp).first..=seg(hold.grasp).last).contains(&hold.grasp_sample));
        assert!((seg(release).first..=seg(release).last).contains(&release_sample));
        let lowest = (0..program.samples().len() as u32)
            .map(g)
            .fold(f32::MAX, f32::min);
        for j in hold.grasp_sample..release_sample {
            assert!(g(j) < open - 0.01, "closed at sample {j}");
            assert_eq!(d.resources.held_at(j), Some(hold.frame));
        }
        assert!(g(release_sample) > lowest + 0.01);
        let last = program.samples().len() as u32 - 1;
        assert_eq!(d.resources.held_at(last), None);
        assert_eq!(d.resources.held_at(0), None);
    }
    let r = reach();
    assert!(!r.resources.gripper);
    assert!(r.resources.holds.is_empty());
}

#[test]
fn machine_has_one_state_per_segment_with_the_papers_conditions() {
    let learned = &library().stir;
    let d = stir();
    let program = &*learned.program;
    assert_eq!(d.machine.states.len(), program.segments().len());
    let mut next = 0;
    for (state, seg) in d.machine.states.iter().zip(program.segments()) {
        assert_eq!(state.action.kind, seg.kind);
        assert_eq!(
            (state.action.first, state.action.last),
            (seg.first, seg.last)
        );
        assert_eq!(state.action.first, next, "actions tile the samples");
        next = state.action.last + 1;
        let t = |j: u32| program.samples()[j as usize].sample.t;
        assert!((state.action.duration - (t(seg.last) - t(seg.first))).abs() < 1e-6);
        let expected: Vec<u8> = match seg.kind {
            SegmentKind::Object { frame } => vec![frame],
            SegmentKind::Transfer { from, to } => vec![from, to],
        }
        .into_iter()
        .filter(|f| *f >= 1)
        .collect();
        assert_eq!(state.condition.frames.as_slice(), expected.as_slice());
    }
    let text = d.to_string();
    assert!(text.contains("c = {spoon, bowl}"), "{text}");
    assert!(text.contains("c = {ε}"), "{text}");
    assert!(
        text.contains("grasps spoon") && text.contains("releases spoon"),
        "{text}"
    );
    assert!(text.ends_with("s_F: done\n"), "{text}");
}

#[test]
fn descriptors_round_trip_through_postcard() {
    let d = stir();
    let bytes = postcard::to_stdvec(&d).unwrap();
    let back: Desc = postcard::from_bytes(&bytes).unwrap();
    assert_eq!(back, d);
}

// ---------------------------------------------------------------------------
// Matching.

/// `match_objects` with the default settings and nothing latched.
fn matched(
    resources: &teachonce_core::behavior::Resources<M, S>,
    scene: &[SceneObject],
    excluded: &dyn Fn(usize) -> bool,
) -> teachonce_core::behavior::Match<M> {
    match_objects(resources, scene, &[], excluded, &MatchConfig::default()).unwrap()
}

fn moved(o: &SceneObject, name_: &str, dx: [f32; 3]) -> SceneObject {
    let mut o = o.clone();
    o.name = name(name_);
    for (p, d) in o.pose.position.iter_mut().zip(dx) {
        *p += d;
    }
    o
}

#[test]
fn matching_keeps_the_demonstrated_distances_and_reports_every_choice() {
    let d = stir();
    let spoon = moved(&demo_object("spoon"), "spoon_2", [0.0; 3]);
    let bowl = demo_object("bowl");
    let far_bowl = moved(&bowl, "bowl_far", [0.3, 0.2, 0.0]);
    let near_bowl = moved(&bowl, "bowl_near", [0.01, 0.0, 0.0]);
    let cup = object("cup", "cup", [0.2, 0.2, 0.0], Q_DOWN, 0.03);
    let none = |_: usize| false;
    // Either scene order: the bowl keeping the spoon-bowl distance is taken.
    for scene in [
        vec![
            cup.clone(),
            far_bowl.clone(),
            spoon.clone(),
            near_bowl.clone(),
        ],
        vec![
            near_bowl.clone(),
            spoon.clone(),
            cup.clone(),
            far_bowl.clone(),
        ],
    ] {
        let m = matched(&d.resources, &scene, &none);
        let spoon_choice = m.choices[0];
        let bowl_choice = m.choices[1];
        assert_eq!(
            scene[usize::from(spoon_choice.object.unwrap())].name,
            spoon.name
        );
        assert_eq!(spoon_choice.rule, Rule::Only);
        assert_eq!(
            scene[usize::from(bowl_choice.object.unwrap())].name,
            near_bowl.name
        );
        assert_eq!(bowl_choice.rule, Rule::Relations);
        assert_eq!(bowl_choice.candidates, 2);
        assert!(m.exhaustive);
        let ignored: Vec<_> = teachonce_core::behavior::Match::ignored(&d.resources, &scene)
            .map(|(_, o)| o.name.as_str())
            .collect();
        assert_eq!(ignored, ["cup"]);
        // Strict refuses the cup, by its index.
        let strict = MatchConfig {
            strict: true,
            ..MatchConfig::default()
        };
        let cup_index = scene.iter().position(|o| o.name == cup.name).unwrap();
        assert_eq!(
            match_objects(&d.resources, &scene, &[], &none, &strict),
            Err(Error::UnknownObjectKind { object: cup_index })
        );
    }
    // The demonstrated name wins over the relations when present.
    let named = demo_object("bowl"); // name `bowl`
    let scene = vec![
        spoon.clone(),
        near_bowl.clone(),
        moved(&named, "bowl", [0.3, 0.2, 0.0]),
    ];
    let m = matched(&d.resources, &scene, &none);
    assert_eq!(m.choices[1].object, Some(2));
    assert_eq!(m.choices[1].rule, Rule::Name);
    // A required name takes nothing else.
    let mut strict_name = d.clone();
    strict_name.resources.objects[1].name_required = true;
    let scene = vec![spoon.clone(), near_bowl.clone()];
    let m = matched(&strict_name.resources, &scene, &none);
    assert_eq!(m.choices[1].object, None);
    assert_eq!(m.choices[1].rule, Rule::Missing);
    // Excluded objects (used by another behavior) are not taken.
    let excluded = |k: usize| k == 1;
    let scene = vec![spoon.clone(), near_bowl.clone(), far_bowl.clone()];
    let m = matched(&d.resources, &scene, &excluded);
    assert_eq!(m.choices[1].object, Some(2));
}

#[test]
fn matching_ties_go_to_scene_order_and_the_budget_bounds_the_search() {
    let d = stir();
    let spoon = demo_object("spoon");
    let bowl = demo_object("bowl");
    let none = |_: usize| false;
    // Two unnamed bowls mirrored about the spoon (at y = 0, so both differences are
    // exact): the same relation cost to the bit, a tie, which scene order breaks.
    let mut spoon_at = spoon.clone();
    spoon_at.pose.position = [0.5, 0.0, 0.0];
    let at = |name_: &str, y: f32| {
        let mut o = moved(&bowl, name_, [0.0; 3]);
        o.pose.position = [0.6, y, 0.03];
        o
    };
    let (a, b) = (at("bowl_a", 0.3), at("bowl_b", -0.3));
    for scene in [
        [spoon_at.clone(), a.clone(), b.clone()],
        [spoon_at.clone(), b.clone(), a.clone()],
    ] {
        let m = matched(&d.resources, &scene, &none);
        assert_eq!(
            m.choices[1].object,
            Some(1),
            "the first of equals in scene order"
        );
        assert_eq!(m.choices[1].rule, Rule::Relations);
    }
    // Forty bowls and a budget of 8 nodes: still an assignment, flagged non-exhaustive.
    let mut crowd = vec![spoon.clone()];
    for i in 0..40 {
        crowd.push(moved(&bowl, &format!("b{i}"), [0.01 * i as f32, 0.0, 0.0]));
    }
    let tight = MatchConfig {
        budget: 8,
        ..MatchConfig::default()
    };
    let m = match_objects(&d.resources, &crowd, &[], &none, &tight).unwrap();
    assert!(!m.exhaustive);
    assert!(m.choices.iter().all(|c| c.object.is_some()));
    let full = match_objects(
        &d.resources,
        &crowd,
        &[],
        &none,
        &MatchConfig {
            budget: 1 << 20,
            ..tight
        },
    )
    .unwrap();
    assert!(full.exhaustive);
    assert_eq!(
        full.choices[1].object,
        Some(1),
        "the unmoved bowl keeps the distance exactly"
    );
}

// ---------------------------------------------------------------------------
// The executive on scripted timelines.

/// What the simulated device did at one poll.
#[derive(Clone, Debug, PartialEq)]
struct Tick {
    t: f32,
    decision: Decision,
}

/// A scene timeline (each entry the complete scene from its time on), requests
/// `(t, behavior, priority)`, run at `dt` with the demonstrations' 100 Hz samples.
struct Script {
    behaviors: Vec<Desc>,
    timeline: Vec<(f32, Vec<SceneObject>)>,
    /// `(t, behavior, Some(priority))` requests, `(t, behavior, None)` cancels, in
    /// time order.
    calls: Vec<(f32, u8, Option<u8>)>,
    until: f32,
}

struct Run {
    events: Vec<Event>,
    ticks: Vec<Tick>,
    exec: Exec,
}

const DT: f32 = 0.05;
/// Samples per tick (100 Hz demonstrations).
const STEP: u32 = 5;
/// Ticks of a deceleration.
const DECEL_TICKS: u32 = 3;

fn scene_at(timeline: &[(f32, Vec<SceneObject>)], t: f32) -> &[SceneObject] {
    timeline
        .iter()
        .rev()
        .find(|(from, _)| *from <= t)
        .map_or(&[], |(_, s)| s.as_slice())
}

/// Runs `script` and checks at every tick: one behavior at most on the arm, no
/// segment entered without its objects, no behavior using the gripper while another
/// holds an object in it.
fn run(script: &Script) -> Run {
    let mut exec = Exec::new(MatchConfig::default());
    for d in &script.behaviors {
        exec.add(d.clone()).unwrap();
    }
    let mut issued = 0;
    let mut cursor: Option<(u8, u16, u32)> = None;
    let mut decel: Option<u32> = None;
    let mut events = Vec::new();
    let mut ticks = Vec::new();
    let here = pose([0.3, 0.0, 0.45], Q_DOWN);
    let mut step = 0u32;
    loop {
        let t = step as f32 * DT;
        if t > script.until {
            break;
        }
        step += 1;
        while let Some(&(at, b, call)) = script.calls.get(issued) {
            if at > t {
                break;
            }
            match call {
                Some(priority) => exec.request(t, b, priority).unwrap(),
                None => exec.cancel(t, b).unwrap(),
            }
            issued += 1;
        }
        let scene = scene_at(&script.timeline, t);
        let progress = match (cursor, decel) {
            (Some(_), Some(0)) | (None, _) => Progress::Still,
            (Some((b, seg, j)), None) => {
                let last = exec.descriptor(b).unwrap().machine.states[usize::from(seg)]
                    .action
                    .last;
                if j >= last {
                    Progress::SegmentDone
                } else {
                    Progress::InSegment { sample: j }
                }
            }
            (Some((_, _, j)), Some(_)) => Progress::InSegment { sample: j },
        };
        // What a conductor asks ahead of the boundary to run through it: the poll's
        // own decision, asked without changing anything.
        let flows = match (progress, cursor) {
            (Progress::SegmentDone, Some((b, seg, _))) => {
                while let Some(e) = exec.pop_event() {
                    events.push(e);
                }
                let flows = exec.flows_on(scene).unwrap();
                assert_eq!(exec.pop_event(), None, "flows_on reports nothing");
                Some((b, seg, flows))
            }
            _ => None,
        };
        let decision = exec
            .poll(
                t,
                scene,
                &ArmStatus {
                    pose: here,
                    progress,
                },
            )
            .unwrap();
        if let Some((b, seg, flows)) = flows {
            let next = Decision::Run {
                behavior: b,
                segment: seg + 1,
                entry: Entry::Next,
            };
            assert_eq!(
                flows == Some(seg + 1),
                decision == next,
                "{flows:?} {decision:?}"
            );
        }
        while let Some(e) = exec.pop_event() {
            events.push(e);
        }
        match decision {
            Decision::Idle => {
                cursor = None;
                decel = None;
            }
            Decision::Run {
                behavior,
                segment,
                entry,
            } => {
                let d = exec.descriptor(behavior).unwrap();
                let action = d.machine.states[usize::from(segment)].action;
                if entry != Entry::Continue {
                    check_entry(&exec, behavior, segment, entry, scene);
                }
                let j = match (entry, cursor) {
                    (Entry::Continue, Some((_, _, j))) => (j + STEP).min(action.last),
                    (Entry::Resume { from_sample }, _) => from_sample,
                    _ => action.first,
                };
                cursor = Some((behavior, segment, j));
                decel = None;
            }
            Decision::Decelerate { behavior, segment } => {
                let left = decel.unwrap_or(DECEL_TICKS).saturating_sub(1);
                decel = Some(left);
                if let Some((b, s, j)) = cursor {
                    assert_eq!((b, s), (behavior, segment));
                    let last = exec.descriptor(b).unwrap().machine.states[usize::from(s)]
                        .action
                        .last;
                    cursor = Some((b, s, (j + 1).min(last)));
                }
            }
        }
        check_exclusion(&exec, script.behaviors.len());
        ticks.push(Tick { t, decision });
    }
    Run {
        events,
        ticks,
        exec,
    }
}

/// Entering `segment`: every object of its condition is in the scene or in this
/// behavior's gripper (grasped in an earlier segment), and the arm is free of others.
fn check_entry(exec: &Exec, b: u8, segment: u16, entry: Entry, scene: &[SceneObject]) {
    let d = exec.descriptor(b).unwrap();
    let state = &d.machine.states[usize::from(segment)];
    for &frame in &state.condition.frames {
        let need = d.resources.need(frame).unwrap();
        let in_hand = entry != Entry::Start
            && segment > 0
            && d.resources.held_after(segment - 1) == Some(frame);
        let seen = scene
            .iter()
            .any(|o| o.kind == need.kind && (!need.name_required || o.name == need.name));
        assert!(
            in_hand || seen,
            "{} entered segment {segment} without `{}`",
            d.name,
            need.kind
        );
    }
}

fn check_exclusion(exec: &Exec, count: usize) {
    let ids = 0..count as u8;
    let on_arm: Vec<u8> = ids
        .clone()
        .filter(|&b| {
            matches!(
                exec.phase(b),
                Some(Phase::Running { .. } | Phase::Stopping { .. })
            )
        })
        .collect();
    assert!(on_arm.len() <= 1, "two behaviors on the arm: {on_arm:?}");
    let holders: Vec<u8> = ids.clone().filter(|&b| exec.holding(b).is_some()).collect();
    assert!(
        holders.len() <= 1,
        "two behaviors hold the gripper: {holders:?}"
    );
    if let (Some(&r), Some(&h)) = (on_arm.first(), holders.first()) {
        assert!(
            r == h || !exec.descriptor(r).unwrap().resources.gripper,
            "{} uses the gripper while {} holds it",
            exec.descriptor(r).unwrap().name,
            exec.descriptor(h).unwrap().name
        );
    }
}

fn kinds(events: &[Event], who: &str) -> Vec<(f32, u16, EventKind)> {
    events
        .iter()
        .filter(|e| e.behavior.as_str() == who)
        .map(|e| (e.t, e.segment, e.kind.clone()))
        .collect()
}

/// The first event of `who` satisfying `what`: time, segment, kind.
fn first(
    events: &[Event],
    who: &str,
    what: impl Fn(&(f32, u16, EventKind)) -> bool,
) -> Option<(f32, u16, EventKind)> {
    kinds(events, who).into_iter().find(what)
}

/// [`run`], printing the events (seen with `--nocapture`).
fn run_logged(script: &Script) -> Run {
    let r = run(script);
    for e in &r.events {
        println!("{e}");
    }
    r
}

/// The first pause of `who`: time, segment, reason.
fn first_pause(events: &[Event], who: &str) -> (f32, u16, Reason) {
    events
        .iter()
        .find_map(|e| match &e.kind {
            EventKind::Paused { reason } if e.behavior.as_str() == who => {
                Some((e.t, e.segment, reason.clone()))
            }
            _ => None,
        })
        .expect("a pause")
}

fn time_of(events: &[Event], who: &str, what: impl Fn(&EventKind) -> bool) -> Option<f32> {
    events
        .iter()
        .find(|e| e.behavior.as_str() == who && what(&e.kind))
        .map(|e| e.t)
}

fn finished(e: &EventKind) -> bool {
    matches!(e, EventKind::Finished { holding: None })
}

/// `stir` and `place` requested at 0 with equal priority; `present` from the start,
/// `late` added at `at`.
fn stir_and_place_with_late(present: &[&str], late: &str, at: f32) -> Run {
    let mut later = present.to_vec();
    later.push(late);
    run_logged(&Script {
        behaviors: vec![stir(), place()],
        timeline: vec![(0.0, scene_of(present)), (at, scene_of(&later))],
        calls: vec![(0.0, 0, Some(1)), (0.0, 1, Some(1))],
        until: 80.0,
    })
}

#[test]
fn t5_story_stir_pauses_for_the_bowl_place_is_refused_then_runs() {
    let d_stir = stir();
    let spoon_frame = d_stir.resources.holds[0].frame;
    let pause_segment = d_stir
        .machine
        .states
        .iter()
        .position(|s| s.condition.frames.len() == 2 && s.condition.frames[0] == spoon_frame)
        .unwrap() as u16;
    let r = stir_and_place_with_late(&["spoon", "object", "destination"], "bowl", 6.0);
    let ev = &r.events;
    // stir starts at once, grasps the spoon, pauses before the transfer to the bowl.
    assert_eq!(time_of(ev, "stir", |k| *k == EventKind::Started), Some(0.0));
    let paused = first_pause(ev, "stir");
    assert_eq!(paused.1, pause_segment);
    assert_eq!(
        paused.2,
        Reason::Missing {
            object: name("bowl")
        }
    );
    assert!(paused.0 < 6.0);
    // place is refused meanwhile: the gripper holds the spoon.
    let refused = first(ev, "place", |(t, _, k)| {
        *t >= paused.0 && matches!(k, EventKind::Refused { .. })
    })
    .expect("place refused");
    assert_eq!(
        refused.2,
        EventKind::Refused {
            reason: Reason::GripperHeldBy { by: name("stir") }
        }
    );
    assert!(time_of(ev, "place", |k| *k == EventKind::Started).unwrap() > 6.0);
    // stir resumes when the bowl appears, in the arm's place (no approach needed).
    let resumed = time_of(ev, "stir", |k| *k == EventKind::Resumed).unwrap();
    assert!(
        (6.0..6.0 + 2.0 * DT).contains(&resumed),
        "resumed at {resumed}"
    );
    let resume_tick = r.ticks.iter().find(|t| t.t == resumed).unwrap();
    assert_eq!(
        resume_tick.decision,
        Decision::Run {
            behavior: 0,
            segment: pause_segment,
            entry: Entry::Next
        }
    );
    // stir finishes (spoon put back), then place starts and finishes.
    let stir_done = time_of(ev, "stir", finished).unwrap();
    let place_start = time_of(ev, "place", |k| *k == EventKind::Started).unwrap();
    assert!(place_start >= stir_done);
    assert!(time_of(ev, "place", finished).unwrap() > place_start);
    // Every segment of stir ran, in order.
    let entered: Vec<u16> = kinds(ev, "stir")
        .into_iter()
        .filter(|(_, _, k)| {
            matches!(
                k,
                EventKind::Started | EventKind::Entered | EventKind::Resumed
            )
        })
        .map(|(_, s, _)| s)
        .collect();
    assert_eq!(entered, (0..d_stir.machine.len()).collect::<Vec<_>>());
    assert_eq!(r.exec.dropped_events(), 0);
}

#[test]
fn spoon_absent_at_first_place_runs_first_then_stir() {
    let r = stir_and_place_with_late(&["bowl", "object", "destination"], "spoon", 8.0);
    let ev = &r.events;
    // stir's first state needs nothing; it pauses before the spoon, holding nothing.
    let paused = first_pause(ev, "stir");
    assert_eq!(
        paused.2,
        Reason::Missing {
            object: name("spoon")
        }
    );
    assert_eq!(
        r.exec.descriptor(0).unwrap().first_object_state(),
        Some(paused.1)
    );
    // place takes the arm at that boundary and runs to its end before stir goes on.
    let place_start = time_of(ev, "place", |k| *k == EventKind::Started).unwrap();
    assert_eq!(place_start, paused.0);
    let place_done = time_of(ev, "place", finished).unwrap();
    let stir_resumed = time_of(ev, "stir", |k| *k == EventKind::Resumed).unwrap();
    assert!(stir_resumed >= place_done && stir_resumed >= 8.0);
    // The arm moved for place: stir resumes with an approach from the actual pose.
    let tick = r.ticks.iter().find(|t| t.t == stir_resumed).unwrap();
    assert!(matches!(
        tick.decision,
        Decision::Run {
            behavior: 0,
            entry: Entry::Resume { .. },
            ..
        }
    ));
    assert!(time_of(ev, "stir", finished).is_some());
}

/// `first` requested at 0 (priority 1), `second` at `at` (priority 5); `first` is
/// preempted by `second`: the run and that event (time, segment, kind).
fn urgent_second(
    first_: Desc,
    second: Desc,
    scene: Vec<SceneObject>,
    at: f32,
    until: f32,
) -> (Run, (f32, u16, EventKind)) {
    let (who, by) = (first_.name.clone(), second.name.clone());
    let r = run_logged(&Script {
        behaviors: vec![first_, second],
        timeline: vec![(0.0, scene)],
        calls: vec![(0.0, 0, Some(1)), (at, 1, Some(5))],
        until,
    });
    let preempted = first(&r.events, &who, |(_, _, k)| {
        matches!(k, EventKind::Preempted { .. })
    })
    .expect("preempted at its first safe point after the request");
    assert_eq!(preempted.2, EventKind::Preempted { by });
    (r, preempted)
}

#[test]
fn higher_priority_takes_over_at_the_next_safe_point_only() {
    let d_stir = stir();
    let hold = d_stir.resources.holds[0];
    let all = scene_of(&["spoon", "bowl", "object", "destination"]);
    // place (priority 5) is requested while stir holds the spoon.
    let grasp_t = 4.0;
    let (r, preempted) = urgent_second(d_stir.clone(), place(), all, grasp_t, 70.0);
    let ev = &r.events;
    // The first boundary after the request at which stir's gripper is empty: the
    // one after the release.
    let release = hold.release.unwrap();
    assert_eq!(preempted.1, release + 1);
    assert_eq!(
        time_of(ev, "place", |k| *k == EventKind::Started),
        Some(preempted.0)
    );
    // Between the request and the preemption stir went on through its segments.
    let went_on: Vec<u16> = kinds(ev, "stir")
        .into_iter()
        .filter(|(t, _, k)| *t > grasp_t && *t <= preempted.0 && *k == EventKind::Entered)
        .map(|(_, s, _)| s)
        .collect();
    assert!(!went_on.is_empty() && went_on.iter().all(|s| *s <= release));
    let place_done = time_of(ev, "place", finished).unwrap();
    let stir_resumed = time_of(ev, "stir", |k| *k == EventKind::Resumed).unwrap();
    assert!(stir_resumed >= place_done);
    assert!(time_of(ev, "stir", finished).unwrap() > stir_resumed);
}

#[test]
fn an_object_lost_mid_segment_stops_the_behavior_which_resumes_where_it_stopped() {
    let d = reach();
    let transfer = d
        .machine
        .states
        .iter()
        .position(|s| {
            s.condition.frames.len() == 1 && matches!(s.action.kind, SegmentKind::Transfer { .. })
        })
        .unwrap() as u16;
    let start_of_transfer = d.machine.states[..usize::from(transfer)]
        .iter()
        .map(|s| s.action.duration + 0.01)
        .sum::<f32>();
    let lost_at = start_of_transfer + 0.5;
    let script = Script {
        behaviors: vec![d],
        timeline: vec![
            (0.0, scene_of(&["mark"])),
            (lost_at, vec![]),
            (lost_at + 2.0, scene_of(&["mark"])),
        ],
        calls: vec![(0.0, 0, Some(0))],
        until: 20.0,
    };
    let r = run_logged(&script);
    let ev = &r.events;
    let stopped = first(ev, "reach", |(_, _, k)| {
        matches!(k, EventKind::Stopped { .. })
    })
    .unwrap();
    assert_eq!(stopped.1, transfer);
    assert_eq!(stopped.2, EventKind::Stopped { lost: name("mark") });
    // Decelerate for the deceleration's ticks, then idle while the mark is away.
    let after: Vec<&Tick> = r.ticks.iter().filter(|t| t.t >= stopped.0).collect();
    let decelerating = after
        .iter()
        .take_while(|t| matches!(t.decision, Decision::Decelerate { .. }))
        .count();
    assert_eq!(decelerating as u32, DECEL_TICKS);
    let resumed = r
        .ticks
        .iter()
        .find(|t| {
            t.t > stopped.0
                && matches!(
                    t.decision,
                    Decision::Run {
                        entry: Entry::Resume { .. },
                        ..
                    }
                )
        })
        .unwrap();
    assert!(resumed.t >= lost_at + 2.0);
    let Decision::Run {
        segment,
        entry: Entry::Resume { from_sample },
        ..
    } = resumed.decision
    else {
        unreachable!()
    };
    assert_eq!(segment, transfer);
    let action = r.exec.descriptor(0).unwrap().machine.states[usize::from(transfer)].action;
    assert!(
        from_sample > action.first && from_sample < action.last,
        "mid-segment"
    );
    assert!(time_of(ev, "reach", finished).is_some());
}

#[test]
fn cancel_waits_for_a_safe_point_and_a_finished_grasp_keeps_the_gripper() {
    // A T1-like grasp that ends holding its target: it keeps the gripper until
    // cancelled, and place is refused meanwhile.
    let grasp = descriptor("grasp", &learn_series(Series::S1, 1, 0));
    assert!(grasp.resources.holds[0].release.is_none());
    let mut scene = scene_of(&["object", "destination"]);
    scene.extend(learn_series(Series::S1, 1, 0).objects);
    let script = Script {
        behaviors: vec![grasp, place()],
        timeline: vec![(0.0, scene)],
        calls: vec![(0.0, 0, Some(2)), (0.0, 1, Some(1))],
        until: 40.0,
    };
    let mut r = run(&script);
    let ev = &r.events;
    assert!(matches!(
            ev.iter()
                .find(|e| e.behavior.as_str() == "grasp"
                    && matches!(e.kind, EventKind::Finished { .. }))
                .unwrap()
                .kind,
            EventKind::Finished { holding: Some(_) }
        ));
    assert!(time_of(ev, "place", |k| *k == EventKind::Started).is_none());
    assert!(ev.iter().any(|e| e.behavior.as_str() == "place"
        && e.kind
            == EventKind::Refused {
                reason: Reason::GripperHeldBy { by: name("grasp") }
            }));
    assert!(r.exec.holding(0).is_some());
    // Requested again while it holds: refused, it keeps the gripper.
    r.exec.request(40.0, 0, 2).unwrap();
    assert_eq!(
        r.exec.pop_event().map(|e| e.kind),
        Some(EventKind::Refused {
            reason: Reason::GripperHeldBy { by: name("grasp") }
        })
    );
    assert!(r.exec.holding(0).is_some());
    r.exec.cancel(40.0, 0).unwrap();
    assert_eq!(r.exec.phase(0), Some(Phase::Idle));
    assert_eq!(r.exec.holding(0), None);
    let decision = r
        .exec
        .poll(
            40.0,
            &script.timeline[0].1,
            &ArmStatus {
                pose: pose([0.3, 0.0, 0.45], Q_DOWN),
                progress: Progress::Still,
            },
        )
        .unwrap();
    assert!(matches!(
        decision,
        Decision::Run {
            behavior: 1,
            segment: 0,
            entry: Entry::Start
        }
    ));
    // place runs now: its slot cannot be replaced; the idle grasp slot can.
    assert_eq!(
        r.exec.replace(1, reach()),
        Err(Error::BehaviorBusy { index: 1 })
    );
    r.exec.replace(0, reach()).unwrap();
    assert_eq!(r.exec.descriptor(0).unwrap().name.as_str(), "reach");
    assert_eq!(r.exec.phase(0), Some(Phase::Idle));
}

// ---------------------------------------------------------------------------
// Properties over random timelines.

const KINDS: [&str; 5] = ["spoon", "bowl", "object", "destination", "mark"];

/// Per object kind, toggle times (presence flips at each, present at 0); per
/// behavior a request `(t, priority)` and maybe a cancel time.
#[derive(Clone, Debug)]
struct Case {
    toggles: Vec<Vec<f32>>,
    requests: Vec<(f32, u8)>,
    cancels: Vec<Option<f32>>,
}

fn arb_case() -> impl Strategy<Value = Case> {
    let toggles = prop::collection::vec(
        prop::collection::vec(0.0f32..40.0, 0..5).prop_map(|mut v| {
            v.sort_by(f32::total_cmp);
            v
        }),
        KINDS.len(),
    );
    let requests = prop::collection::vec((0.0f32..30.0, 0u8..3), 3);
    let cancels = prop::collection::vec(prop::option::weighted(0.15, 0.0f32..60.0), 3);
    (toggles, requests, cancels).prop_map(|(toggles, requests, cancels)| Case {
        toggles,
        requests,
        cancels,
    })
}

impl Case {
    fn present(&self, kind: usize, t: f32) -> bool {
        // Present at t = 0 when the number of toggles before t is even.
        self.toggles[kind].iter().filter(|x| **x <= t).count() % 2 == 0
    }

    fn calls(&self) -> Vec<(f32, u8, Option<u8>)> {
        let requests = self
            .requests
            .iter()
            .enumerate()
            .map(|(b, &(t, p))| (t, b as u8, Some(p)));
        let cancels = self
            .cancels
            .iter()
            .enumerate()
            .filter_map(|(b, c)| c.map(|t| (t, b as u8, None)));
        let mut calls: Vec<_> = requests.chain(cancels).collect();
        calls.sort_by(|a, b| a.0.total_cmp(&b.0));
        calls
    }

    fn script(&self) -> Script {
        let mut times: Vec<f32> = self.toggles.iter().flatten().copied().collect();
        times.push(0.0);
        times.sort_by(f32::total_cmp);
        times.dedup();
        let timeline = times
            .iter()
            .map(|&t| {
                let kinds: Vec<&str> = (0..KINDS.len())
                    .filter(|&k| self.present(k, t))
                    .map(|k| KINDS[k])
                    .collect();
                (t, scene_of(&kinds))
            })
            .collect();
        Script {
            behaviors: vec![stir(), place(), reach()],
            timeline,
            calls: self.calls(),
            until: 200.0,
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1000, ..ProptestConfig::default() })]

    /// Exclusion and entry conditions (checked at every tick by `run`), determinism,
    /// and liveness: a behavior whose objects are all present at the end finishes (or
    /// is cancelled as asked) unless it waits for a behavior stuck on a missing
    /// object, and the events say so.
    #[test]
    fn executive_properties_over_random_timelines(case in arb_case()) {
        let script = case.script();
        let first = run(&script);
        let second = run(&script);
        prop_assert_eq!(&first.events, &second.events, "events are deterministic");
        prop_assert_eq!(&first.ticks, &second.ticks);
        let end = script.until;
        let missing_at_end: BTreeSet<&str> =
            (0..KINDS.len()).filter(|&k| !case.present(k, end)).map(|k| KINDS[k]).collect();
        let names = ["stir", "place", "reach"];
        let stuck = |b: usize| {
            let d = &script.behaviors[b];
            d.resources.objects.iter().any(|n| missing_at_end.contains(n.kind.as_str()))
        };
        for (b, who) in names.iter().enumerate() {
            let last_end = first.events.iter().rev().find(|e| e.behavior.as_str() == *who
                && matches!(e.kind, EventKind::Finished { .. } | EventKind::Cancelled | EventKind::Requested { .. }));
            let done = last_end.is_some_and(|e| finished(&e.kind) || e.kind == EventKind::Cancelled);
            if missing_at_end.is_empty() {
                prop_assert!(done, "{} did not finish with every object present", who);
                continue;
            }
            if done {
                continue;
            }
            // Unfinished: its last word is a pause, stop or refusal explained by a
            // missing object, its own or that of the behavior holding what it needs.
            let last = first.events.iter().rev().find(|e| e.behavior.as_str() == *who
                && matches!(e.kind, EventKind::Paused { .. } | EventKind::Refused { .. } | EventKind::Stopped { .. }));
            let reason = match last.map(|e| &e.kind) {
                Some(EventKind::Paused { reason }) | Some(EventKind::Refused { reason }) => reason.clone(),
                Some(EventKind::Stopped { lost }) => Reason::Missing { object: lost.clone() },
                other => return Err(TestCaseError::fail(format!("{who} unfinished without a reason: {other:?}"))),
            };
            match &reason {
                Reason::Missing { object } => prop_assert!(missing_at_end.contains(object.as_str()) && stuck(b)),
                Reason::GripperHeldBy { by } | Reason::ObjectBusy { by, .. } => {
                    let holder = names.iter().position(|n| *n == by.as_str()).unwrap();
                    prop_assert!(stuck(holder), "{} waits for {} which is not stuck", who, by);
                }
                other => return Err(TestCaseError::fail(format!("{who}: unexpected last reason {other}"))),
            }
        }
    }
}

// ---------------------------------------------------------------------------
// Selection.

/// An expected verdict: `"ready"`, or `"partial: OBJECT"` / `"blocked: OBJECT"`
/// with the object waited for.
fn expected_verdict(spec: &str) -> (Standing, Option<Reason>) {
    let missing = |o: &str| Some(Reason::Missing { object: name(o) });
    match spec.split_once(": ") {
        None => (Standing::Ready, None),
        Some(("partial", o)) => (Standing::Partial, missing(o)),
        Some(("blocked", o)) => (Standing::Blocked, missing(o)),
        Some(_) => panic!("bad spec {spec}"),
    }
}

/// Objects by kind, with the red bowl?, the top behavior, the verdicts of
/// `[stir, place, reach, stir_red]`.
type SelectionRow = (
    &'static [&'static str],
    bool,
    Option<&'static str>,
    [&'static str; 4],
);

#[test]
fn selection_picks_the_right_behavior_and_explains_every_refusal() {
    let mut stir_red = stir();
    stir_red.name = name("stir_red");
    stir_red.resources.objects[1].name = name("red_bowl");
    stir_red.resources.objects[1].name_required = true;
    let behaviors = vec![stir(), place(), reach(), stir_red];
    let red_bowl = moved(&demo_object("bowl"), "red_bowl", [0.0; 3]);
    // Every scene also holds a cup, a kind no behavior uses: ignored everywhere.
    let cup = object("cup", "cup", [0.4, 0.0, 0.0], Q_DOWN, 0.03);
    #[rustfmt::skip]
    let table: [SelectionRow; 12] = [
        (&[], false, None, ["blocked: spoon", "blocked: object", "blocked: mark", "blocked: spoon"]),
        (&["spoon", "bowl"], false, Some("stir"), ["ready", "blocked: object", "blocked: mark", "partial: red_bowl"]),
        (&["spoon"], false, Some("stir"), ["partial: bowl", "blocked: object", "blocked: mark", "partial: red_bowl"]),
        (&["object", "destination"], false, Some("place"), ["blocked: spoon", "ready", "blocked: mark", "blocked: spoon"]),
        (&["object"], false, Some("place"), ["blocked: spoon", "partial: destination", "blocked: mark", "blocked: spoon"]),
        (&["mark"], false, Some("reach"), ["blocked: spoon", "blocked: object", "ready", "blocked: spoon"]),
        // Two ready: the one using more objects is the more specific task.
        (&["mark", "spoon", "bowl"], false, Some("stir"), ["ready", "blocked: object", "ready", "partial: red_bowl"]),
        // Both stir behaviors ready (the plain one takes the red bowl too): the
        // library's order decides.
        (&["spoon"], true, Some("stir"), ["ready", "blocked: object", "blocked: mark", "ready"]),
        (&[], true, None, ["blocked: spoon", "blocked: object", "blocked: mark", "blocked: spoon"]),
        (&["spoon", "bowl", "object", "destination"], false, Some("stir"), ["ready", "ready", "blocked: mark", "partial: red_bowl"]),
        (&["destination", "bowl"], false, None, ["blocked: spoon", "blocked: object", "blocked: mark", "blocked: spoon"]),
        (&["object", "destination", "mark"], false, Some("place"), ["blocked: spoon", "ready", "ready", "blocked: spoon"]),
    ];
    for (row, (kinds, red, top, expected)) in table.iter().enumerate() {
        let mut scene = scene_of(kinds);
        if *red {
            scene.push(red_bowl.clone());
        }
        scene.push(cup.clone());
        let verdicts = rank::<4, M, S>(&behaviors, &scene, &MatchConfig::default()).unwrap();
        let best = verdicts
            .first()
            .filter(|v| v.standing != Standing::Blocked)
            .map(|v| behaviors[v.behavior].name.as_str());
        assert_eq!(best, *top, "row {row}: top behavior");
        for v in &verdicts {
            let (standing, reason) = expected_verdict(expected[v.behavior]);
            let who = behaviors[v.behavior].name.as_str();
            assert_eq!(v.standing, standing, "row {row}: {who}");
            assert_eq!(
                v.blocked.as_ref().map(|(_, r)| r),
                reason.as_ref(),
                "row {row}: {who}"
            );
            if let Some((k, _)) = &v.blocked {
                let frames = &behaviors[v.behavior].machine.states[usize::from(*k)]
                    .condition
                    .frames;
                assert!(
                    !frames.is_empty(),
                    "row {row}: {who} blocked at a state needing an object"
                );
            }
        }
        // Ranked: standing never improves down the list.
        assert!(verdicts.windows(2).all(|w| w[0].standing <= w[1].standing));
    }
}

#[test]
fn contradictory_demonstrations_are_found() {
    let stir_a = stir();
    let stir_b = descriptor("stir2", &learn_series(Series::T5, 7, 3));
    assert_ne!(stir_a.machine, stir_b.machine, "a different demonstration");
    assert!(contradictory(&stir_a, &stir_b));
    assert!(!contradictory(&stir_a, &place()));
    assert!(!contradictory(&place(), &reach()));
    let mut named = stir_b.clone();
    named.resources.objects[1].name_required = true;
    assert!(
        !contradictory(&stir_a, &named),
        "a required name tells them apart"
    );
}

#[test]
fn latched_objects_keep_their_pose_and_a_strict_executive_refuses_unknown_kinds() {
    // The spoon is reported moving once grasped (it is in the gripper), the bowl
    // appears at 6 s and is pushed while stir stirs in it: the poses to adapt to
    // stay the latched ones.
    let base = scene_of(&["spoon", "bowl"]);
    let shifted = |dx: f32| -> Vec<SceneObject> {
        base.iter()
            .map(|o| moved(o, o.name.as_str(), [dx, 0.0, 0.1]))
            .collect()
    };
    let script = Script {
        behaviors: vec![stir()],
        timeline: vec![
            (0.0, base[..1].to_vec()),
            (6.0, shifted(0.05)),
            (12.0, shifted(0.1)),
        ],
        calls: vec![(0.0, 0, Some(0))],
        until: 13.0,
    };
    let r = run(&script);
    let (b, segment) = r.exec.running().expect("stir runs");
    let d = r.exec.descriptor(b).unwrap();
    let bowl = d
        .resources
        .objects
        .iter()
        .position(|n| n.kind.as_str() == "bowl")
        .unwrap();
    assert!(d.machine.states[usize::from(segment)]
        .condition
        .frames
        .contains(&d.resources.objects[bowl].frame));
    let now = shifted(0.1);
    let objects = r.exec.objects_for(b, &now).unwrap();
    // The spoon was latched when the transfer to it began (t < 6 s), the bowl when
    // the transfer to it began (at 6 s): neither follows the scene afterwards.
    let spoon = 1 - bowl;
    assert_eq!(objects[spoon].as_ref().unwrap().pose, base[0].pose);
    assert_eq!(objects[bowl].as_ref().unwrap().pose, shifted(0.05)[1].pose);
    assert_ne!(objects[bowl].as_ref().unwrap().pose, now[1].pose);
    assert_eq!(r.exec.start_pose(b), Some(pose([0.3, 0.0, 0.45], Q_DOWN)));

    let mut strict = Exec::new(MatchConfig {
        strict: true,
        ..MatchConfig::default()
    });
    strict.add(stir()).unwrap();
    let mut scene = base.clone();
    scene.insert(1, object("cup", "cup", [0.4, 0.0, 0.0], Q_DOWN, 0.03));
    let arm = ArmStatus {
        pose: pose([0.3, 0.0, 0.45], Q_DOWN),
        progress: Progress::Still,
    };
    assert_eq!(
        strict.poll(0.0, &scene, &arm),
        Err(Error::UnknownObjectKind { object: 1 })
    );
    assert_eq!(strict.poll(0.0, &base, &arm), Ok(Decision::Idle));
}

#[test]
fn events_and_decisions_travel_as_postcard() {
    let r = stir_and_place_with_late(&["spoon", "object", "destination"], "bowl", 6.0);
    for e in &r.events {
        let bytes = postcard::to_stdvec(e).unwrap();
        assert!(
            bytes.len() <= 64,
            "an event fits a small frame: {} bytes",
            bytes.len()
        );
        assert_eq!(&postcard::from_bytes::<Event>(&bytes).unwrap(), e);
    }
    for t in &r.ticks {
        let bytes = postcard::to_stdvec(&t.decision).unwrap();
        assert_eq!(
            postcard::from_bytes::<Decision>(&bytes).unwrap(),
            t.decision
        );
    }
}

#[test]
fn an_object_in_use_by_a_preempted_behavior_is_busy_for_the_other() {
    // Two reaches to the one mark; the second, more urgent, preempts the first once
    // that one has latched the mark, then waits for it at its own transfer.
    let mut again = reach();
    again.name = name("reach_again");
    // Halfway through the first reach's transfer to the mark.
    let transfer = usize::from(again.first_object_state().unwrap());
    let states = &again.machine.states;
    let durations: f32 = states[..transfer].iter().map(|s| s.action.duration).sum();
    let urgent_at = durations + 0.5 * states[transfer].action.duration;
    let (r, _) = urgent_second(reach(), again, scene_of(&["mark"]), urgent_at, 30.0);
    let ev = &r.events;
    let paused = first_pause(ev, "reach_again");
    assert_eq!(
        paused.2,
        Reason::ObjectBusy {
            object: name("mark"),
            by: name("reach")
        }
    );
    let first_done = time_of(ev, "reach", finished).unwrap();
    let resumed = time_of(ev, "reach_again", |k| *k == EventKind::Resumed).unwrap();
    assert!(resumed >= first_done);
    assert!(time_of(ev, "reach_again", finished).is_some());
}
