//! The host's computation of a behaviors run: the device's executive
//! ([`Conductor`], the same core code) over programs in memory, tick by tick as the
//! device runs it (`teachonce run --dry-run`, and the tests that check a device's
//! telemetry against it).

use teachonce_core::behavior::{
    run_time, Conductor, Descriptor, Event, EventKind, Executive, GraspConfig, MatchConfig, Reason,
};
use teachonce_core::device::limits::TickMonitor;
use teachonce_core::device::{EXECUTIVE_EVENTS, MAX_BEHAVIORS};
use teachonce_core::wire::{Limits, SceneUpdate};
use teachonce_core::{AdaptConfig, Name, SceneObject, Setpoint, TimeLimits};

use crate::format::program_file::{HostProgram, MAX_FRAMES, MAX_SEGMENTS};

/// A behavior as pushed: its name, the priority it was pushed with, its program.
pub struct PushedBehavior<'a> {
    /// Name.
    pub name: Name,
    /// Priority (higher first).
    pub priority: u8,
    /// The program.
    pub program: &'a HostProgram,
}

/// A request of the run: behavior (index into the behaviors), priority (`None`: the
/// pushed one), run time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BehaviorRequest {
    /// Index into the behaviors.
    pub behavior: usize,
    /// Priority; `None`: the pushed one.
    pub priority: Option<u8>,
    /// Run time, s.
    pub at: f32,
}

/// One telemetry row of a behaviors run.
#[derive(Clone, Debug, PartialEq)]
pub struct ExecutedRow {
    /// Control tick.
    pub tick: u32,
    /// The setpoint (`t` on the run clock, `segment` the behavior's).
    pub setpoint: Setpoint,
    /// The behavior's name.
    pub behavior: Name,
}

/// What a behaviors run did.
#[derive(Clone, Debug, Default)]
pub struct BehaviorsRun {
    /// Telemetry rows, by tick.
    pub rows: Vec<ExecutedRow>,
    /// The executive's events, in order.
    pub events: Vec<Event>,
    /// Ticks run.
    pub ticks: u32,
}

/// Settings of the run (the device's).
#[derive(Clone, Copy, Debug)]
pub struct RunSettings {
    /// The device's limits (speed and acceleration cap the programs' own peaks;
    /// the tick monitor checks every setpoint against them).
    pub limits: Limits,
    /// Control rate, Hz.
    pub rate_hz: u32,
    /// A row every this many ticks with a setpoint.
    pub every: u16,
    /// Transfer model and blend.
    pub config: AdaptConfig,
    /// Ticks after which the computation gives up.
    pub max_ticks: u32,
}

/// The scene objects of a wire scene, as the device keeps them.
pub fn wire_objects(scene: &SceneUpdate) -> Vec<SceneObject> {
    scene
        .objects
        .iter()
        .map(teachonce_core::wire::WireObject::scene_object)
        .collect()
}

/// Runs `requests` of `behaviors` over `timeline` (the scene at 0 first, then the
/// scenes by run time) as the device does: the arm starts at the first scene's tool
/// pose, each tick applies the scenes and requests due, the executive decides, the
/// setpoint is checked by the tick monitor; the run ends when the executive is
/// quiescent and no scene is left.
pub fn compute_behaviors_run(
    behaviors: &[PushedBehavior<'_>],
    requests: &[BehaviorRequest],
    timeline: &[(f32, SceneUpdate)],
    settings: &RunSettings,
) -> Result<BehaviorsRun, String> {
    let first = timeline.first().ok_or("no scene at t = 0")?;
    let cap = TimeLimits {
        max_speed: settings.limits.max_speed,
        max_acceleration: settings.limits.max_acceleration,
        ..TimeLimits::UNLIMITED
    };
    let rate = settings.rate_hz;
    let mut conductor: Conductor<MAX_BEHAVIORS, MAX_FRAMES, MAX_SEGMENTS, EXECUTIVE_EVENTS> =
        Conductor::new(
            Executive::new(MatchConfig::default()),
            settings.config,
            cap,
            rate,
            first.1.tool,
            0.0,
        )
        .map_err(|e| e.to_string())?;
    // Ids in the order of the requests, as the device adds them.
    let mut ids: Vec<usize> = Vec::new();
    for r in requests {
        let b = behaviors
            .get(r.behavior)
            .ok_or_else(|| format!("no behavior {}", r.behavior))?;
        let id = match ids.iter().position(|&i| i == r.behavior) {
            Some(id) => id,
            None => {
                let d = Descriptor::of(b.name.clone(), b.program, &GraspConfig::default())
                    .map_err(|e| format!("{}: {e}", b.name))?;
                conductor
                    .executive_mut()
                    .add(d)
                    .map_err(|e| e.to_string())?;
                ids.push(r.behavior);
                ids.len() - 1
            }
        };
        conductor
            .request_at(r.at, id as u8, r.priority.unwrap_or(b.priority))
            .map_err(|e| e.to_string())?;
    }
    let program_of = |id: usize| {
        ids.get(id)
            .and_then(|&i| behaviors.get(i))
            .ok_or_else(|| format!("no behavior with id {id}"))
    };
    let mut monitor = TickMonitor::new(1.0 / rate as f32, 1);
    let mut scene = wire_objects(&first.1);
    let mut later = timeline.iter().skip(1).peekable();
    let mut run = BehaviorsRun::default();
    loop {
        let tick = conductor.ticks();
        if tick > settings.max_ticks {
            return Err(format!("the run did not end within {tick} ticks"));
        }
        let t = run_time(tick, rate);
        while let Some((_, s)) = later.next_if(|(at, _)| *at <= t) {
            scene = wire_objects(s);
        }
        let wanted = conductor.decide(&scene).map_err(|e| e.to_string())?;
        let behavior = program_of(wanted.map_or(0, usize::from))?;
        let setpoint = conductor
            .advance(behavior.program, &scene)
            .map_err(|e| e.to_string())?;
        run.events
            .extend(std::iter::from_fn(|| conductor.pop_event()));
        if let Some(sp) = setpoint {
            monitor
                .check(&sp, &settings.limits)
                .map_err(|v| format!("tick {tick}: {v}"))?;
            let every = u32::from(settings.every.max(1));
            if tick.is_multiple_of(every) {
                run.rows.push(ExecutedRow {
                    tick,
                    setpoint: sp,
                    behavior: behavior.name.clone(),
                });
            }
        }
        if conductor.quiescent() && later.peek().is_none() {
            run.ticks = conductor.ticks();
            return Ok(run);
        }
    }
}

/// For each of `requested`: `None` if it finished, else why it cannot go on (its
/// last pause or refusal in `events`).
pub fn unfinished<'a>(requested: &'a [Name], events: &[Event]) -> Vec<(&'a Name, Option<Reason>)> {
    requested
        .iter()
        .filter_map(|name| {
            let mine = events.iter().filter(|e| e.behavior == *name);
            let mut finished = false;
            let mut reason = None;
            for e in mine {
                match &e.kind {
                    EventKind::Finished { .. } => finished = true,
                    EventKind::Requested { .. } | EventKind::Started => finished = false,
                    EventKind::Paused { reason: r } | EventKind::Refused { reason: r } => {
                        reason = Some(r.clone());
                    }
                    _ => {}
                }
            }
            (!finished).then_some((name, reason))
        })
        .collect()
}
