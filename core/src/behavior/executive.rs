//! The executive: a queue of requested behaviors sharing one arm and one gripper,
//! run segment by segment, sans-IO.

use heapless::{Deque, Vec};
use serde::{Deserialize, Serialize};

use super::matching::{match_objects, MatchConfig};
use super::selection::{readiness, Others};
use super::{Descriptor, Reason};
use crate::method::pose::Pose;
use crate::method::program::{Name, SceneObject};
use crate::Error;

/// Where the running segment stands, as the caller reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Progress {
    /// Executing the running segment; the program sample of the last setpoint sent.
    InSegment {
        /// Sample index in the program.
        sample: u32,
    },
    /// The last sample of the running segment was sent.
    SegmentDone,
    /// The arm is not moving (idle, or at the end of a deceleration).
    Still,
}

/// What the caller reports at every poll.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ArmStatus {
    /// The arm's actual tool pose (`tool2world`).
    pub pose: Pose,
    /// Where the running segment stands.
    pub progress: Progress,
}

/// How the caller enters the segment of a [`Decision::Run`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Entry {
    /// Segment 0 of a fresh run: adapt the program with `start` = the arm's pose
    /// (latched as `f_0`, [`Executive::start_pose`]) and the objects of
    /// [`Executive::objects_for`].
    Start,
    /// The segment right after the one that just ended, arm untouched: re-adapt from
    /// this segment on (`Adaptation::update(.., from_segment = segment)`) with the
    /// latched start and [`Executive::objects_for`]; the executed segments' frames are
    /// latched, so the stream continues without a jump (use a transfer window that
    /// does not reach into executed segments, `TransferWindow::Tight`).
    Next,
    /// The arm moved since this behavior last ran (another behavior ran, or it was
    /// stopped): re-adapt as for `Next`, then move from the arm's actual pose to the
    /// setpoint of `from_sample` within the speed limit before continuing from there.
    Resume {
        /// Program sample to continue from.
        from_sample: u32,
    },
    /// Keep running the current segment.
    Continue,
}

/// What the arm does next.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Decision {
    /// Nothing runs: hold the arm where it is (a paused behavior keeps its gripper).
    Idle,
    /// Run `segment` of `behavior`.
    Run {
        /// Behavior id.
        behavior: u8,
        /// Segment (state) index.
        segment: u16,
        /// How to enter it.
        entry: Entry,
    },
    /// An object of the running segment disappeared: decelerate to a stop along the
    /// path within the acceleration limit, gripper unchanged, then report
    /// [`Progress::Still`].
    Decelerate {
        /// Behavior id.
        behavior: u8,
        /// The interrupted segment.
        segment: u16,
    },
}

/// What happened, to whom, when.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Event {
    /// Time of the poll (or call) that decided it, seconds.
    pub t: f32,
    /// The behavior.
    pub behavior: Name,
    /// Its segment concerned (the next one for pauses and refusals).
    pub segment: u16,
    /// What happened.
    pub kind: EventKind,
}

/// The executive's decisions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum EventKind {
    /// Queued (or its priority changed).
    Requested {
        /// Its priority (higher first).
        priority: u8,
    },
    /// Took the arm for its first segment.
    Started,
    /// Went on to the next segment.
    Entered,
    /// Stays at the segment boundary.
    Paused {
        /// Why.
        reason: Reason,
    },
    /// Took the arm again after a pause or a stop.
    Resumed,
    /// Gave the arm up at a safe point.
    Preempted {
        /// The behavior that took it.
        by: Name,
    },
    /// Cannot take the arm now (reported when the reason changes).
    Refused {
        /// Why.
        reason: Reason,
    },
    /// An object of the running segment disappeared: decelerating.
    Stopped {
        /// The object.
        lost: Name,
    },
    /// Reached `s_F`.
    Finished {
        /// The object still in the gripper (the behavior keeps the gripper until it
        /// is cancelled).
        holding: Option<Name>,
    },
    /// Cancelled (at once, or at its first safe point).
    Cancelled,
}

impl core::fmt::Display for Event {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{:9.3} s  {}  segment {}: ",
            self.t, self.behavior, self.segment
        )?;
        match &self.kind {
            EventKind::Requested { priority } => write!(f, "requested, priority {priority}"),
            EventKind::Started => write!(f, "started"),
            EventKind::Entered => write!(f, "entered"),
            EventKind::Paused { reason } => write!(f, "paused: {reason}"),
            EventKind::Resumed => write!(f, "resumed"),
            EventKind::Preempted { by } => write!(f, "preempted by `{by}`"),
            EventKind::Refused { reason } => write!(f, "refused: {reason}"),
            EventKind::Stopped { lost } => write!(f, "stopping: `{lost}` disappeared"),
            EventKind::Finished { holding: None } => write!(f, "finished"),
            EventKind::Finished {
                holding: Some(object),
            } => write!(f, "finished, holding `{object}`"),
            EventKind::Cancelled => write!(f, "cancelled"),
        }
    }
}

/// Per slot: `None` if not a candidate for the arm, else why it cannot enter its
/// next segment (`Some(None)`: it can).
type Verdicts<const B: usize> = Vec<Option<Option<Reason>>, B>;

/// Where a behavior is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Phase {
    /// Not requested.
    Idle,
    /// Requested, not started.
    Queued,
    /// Running a segment (holds the arm).
    Running {
        /// The segment.
        segment: u16,
    },
    /// Decelerating after losing an object (holds the arm).
    Stopping {
        /// The interrupted segment.
        segment: u16,
        /// The last sample sent.
        sample: u32,
    },
    /// Stopped inside a segment, waiting for its objects.
    Stopped {
        /// The interrupted segment.
        segment: u16,
        /// The sample to continue from.
        sample: u32,
    },
    /// At a segment boundary, waiting (or preempted).
    Paused {
        /// The segment to enter.
        next: u16,
    },
    /// Reached `s_F`.
    Finished,
}

struct Slot<const M: usize, const S: usize> {
    descriptor: Descriptor<M, S>,
    phase: Phase,
    priority: u8,
    order: u32,
    /// Per object frame (order of `resources.objects`): the latched object.
    latched: Vec<Option<SceneObject>, M>,
    start: Option<Pose>,
    /// The last refusal or pause reported (refusals are reported on change).
    note: Option<Reason>,
    /// The arm moved for another behavior (or decelerated) since this one last ran.
    disturbed: bool,
    cancel: bool,
}

impl<const M: usize, const S: usize> Slot<M, S> {
    /// A slot for `descriptor`, not requested, nothing latched.
    fn idle(descriptor: Descriptor<M, S>) -> Result<Self, Error> {
        let mut latched = Vec::new();
        for _ in &descriptor.resources.objects {
            latched
                .push(None)
                .map_err(|_| Error::TooManyFrames { capacity: M })?;
        }
        Ok(Slot {
            descriptor,
            phase: Phase::Idle,
            priority: 0,
            order: 0,
            latched,
            start: None,
            note: None,
            disturbed: false,
            cancel: false,
        })
    }

    /// The frame this behavior has in the gripper now.
    fn holds(&self) -> Option<u8> {
        let r = &self.descriptor.resources;
        match self.phase {
            Phase::Idle | Phase::Queued => None,
            Phase::Running { segment } => r.held_after(segment.checked_sub(1)?),
            Phase::Paused { next } => r.held_after(next.checked_sub(1)?),
            Phase::Stopping { sample, .. } | Phase::Stopped { sample, .. } => r.held_at(sample),
            Phase::Finished => r.held_after(self.descriptor.machine.len().checked_sub(1)?),
        }
    }

    /// Whether it holds the arm, the gripper or objects beyond the current poll.
    fn in_progress(&self) -> bool {
        match self.phase {
            Phase::Idle | Phase::Queued => false,
            Phase::Finished => self.holds().is_some(),
            _ => true,
        }
    }

    /// The segment it would enter and whether it may (requested and not running).
    fn next_segment(&self) -> Option<u16> {
        match self.phase {
            Phase::Queued => Some(0),
            Phase::Paused { next } => Some(next),
            Phase::Stopped { segment, .. } => Some(segment),
            _ => None,
        }
    }

    fn latched_name(&self, frame: u8) -> Option<Name> {
        let i = self
            .descriptor
            .resources
            .objects
            .iter()
            .position(|n| n.frame == frame)?;
        self.latched.get(i)?.as_ref().map(|o| o.name.clone())
    }

    fn uses(&self, object: &SceneObject) -> bool {
        self.in_progress()
            && self
                .latched
                .iter()
                .flatten()
                .any(|l| l.kind == object.kind && l.name == object.name)
    }
}

/// Runs up to `B` behaviors (objects frames up to `M`, segments up to `S`) on one arm
/// and gripper; keeps up to `E` events (the oldest are dropped when full, and
/// counted). Deterministic: the same calls give the same decisions and events.
///
/// How it decides, at every [`Executive::poll`]:
/// - One behavior at a time runs a segment and holds the arm, the gripper and its
///   objects. While it runs segment `k`, the objects of `c_k` must stay: an object
///   that disappears (and is not in the gripper) stops it: [`Decision::Decelerate`]
///   until the caller reports the arm [`Progress::Still`], never opening the gripper
///   (no release mid-air). It resumes that segment from the sample it stopped at when
///   the object is back.
/// - At the end of a segment (the caller reports [`Progress::SegmentDone`]) the
///   behavior enters the next segment when its condition holds in the current scene;
///   otherwise it pauses at the boundary ([`EventKind::Paused`] with the missing
///   object) and keeps what it holds.
/// - The arm goes to the requested behavior that can enter its next segment, highest
///   priority first, then the one at the boundary, then the earliest request. A
///   boundary at which the behavior holds an object is not a safe point: it continues
///   if it can, and only when it cannot may another behavior take the arm, and only
///   one that does not need the gripper ([`Reason::GripperHeldBy`]). A boundary with
///   the gripper empty is a safe point: a higher-priority behavior preempts there
///   ([`EventKind::Preempted`]).
/// - Every decision is an event with its reason; refusals are reported when the
///   reason changes, not at every poll.
///
/// Latching: when a behavior enters a segment, the objects of its condition are
/// latched: their pose is frozen for the rest of the behavior and the frame keeps
/// that object (by name). Reasons: the executed segments were adapted to those poses,
/// so re-adapting later segments to moved poses would make the path jump at the
/// boundary; once grasped, an object (the spoon) moves with the gripper, so following
/// its reported pose would feed the arm's own motion back into its target, and the
/// segment that puts it back must go where it was taken; and another object of the
/// same kind must not take over the frame halfway through. `f_0` is latched likewise:
/// it is the arm's pose when the behavior started.
///
/// ```
/// use teachonce_core::behavior::{ArmStatus, Decision, Descriptor, Entry, Executive,
///     GraspConfig, MatchConfig, Progress};
/// use teachonce_core::{learn, DemoSample, LearnConfig, Name, Pose, Program, SceneObject};
///
/// let q = [1.0, 0.0, 0.0, 0.0];
/// let at = |x: f32| Pose { position: [x, 0.0, 0.2], orientation: q };
/// let demo: Vec<DemoSample> = (0..50)
///     .map(|j| DemoSample { t: j as f32 * 0.1, pose: at(j as f32 * 0.01), gripper: 0.0 })
///     .collect();
/// let target = SceneObject {
///     name: Name::try_from("target").unwrap(),
///     kind: Name::try_from("target").unwrap(),
///     pose: Pose { position: [0.5, 0.0, 0.2], orientation: q },
///     radius: 0.05,
///     d_max: None,
///     d_blend: None,
/// };
/// let mut program = Program::<64, 4, 8>::new();
/// learn(&demo, &[target.clone()], &LearnConfig::default(), &mut program).unwrap();
/// let reach = Descriptor::<4, 8>::of(Name::try_from("reach").unwrap(), &program,
///     &GraspConfig::default()).unwrap();
///
/// let mut exec = Executive::<2, 4, 8, 16>::new(MatchConfig::default());
/// let id = exec.add(reach).unwrap();
/// exec.request(0.0, id, 1).unwrap();
/// let arm = ArmStatus { pose: at(0.0), progress: Progress::Still };
/// // Segment 0 (at the start) needs nothing: the behavior starts at once.
/// assert_eq!(exec.poll(0.0, &[], &arm).unwrap(),
///     Decision::Run { behavior: id, segment: 0, entry: Entry::Start });
/// // At the end of segment 0 the target is missing: it pauses at the boundary.
/// let done = ArmStatus { pose: at(0.2), progress: Progress::SegmentDone };
/// assert_eq!(exec.poll(2.0, &[], &done).unwrap(), Decision::Idle);
/// // The target appears: it enters the transfer where it stopped (no approach).
/// let still = ArmStatus { pose: at(0.2), progress: Progress::Still };
/// assert_eq!(exec.poll(3.0, &[target], &still).unwrap(),
///     Decision::Run { behavior: id, segment: 1, entry: Entry::Next });
/// while let Some(event) = exec.pop_event() {
///     println!("{event}"); // requested, started, paused: waiting for `target`, resumed
/// }
/// ```
pub struct Executive<const B: usize, const M: usize, const S: usize, const E: usize> {
    slots: Vec<Slot<M, S>, B>,
    events: Deque<Event, E>,
    dropped: u32,
    requests: u32,
    active: Option<u8>,
    config: MatchConfig,
}

impl<const B: usize, const M: usize, const S: usize, const E: usize> Executive<B, M, S, E> {
    /// An executive without behaviors. `config.strict` refuses scene objects of a kind
    /// no behavior uses.
    pub const fn new(config: MatchConfig) -> Self {
        Executive {
            slots: Vec::new(),
            events: Deque::new(),
            dropped: 0,
            requests: 0,
            active: None,
            config,
        }
    }

    /// Adds a behavior, returns its id. [`Error::TooManyBehaviors`] when full.
    pub fn add(&mut self, descriptor: Descriptor<M, S>) -> Result<u8, Error> {
        let full = Error::TooManyBehaviors {
            capacity: B.min(usize::from(u8::MAX)),
        };
        let id = u8::try_from(self.slots.len()).map_err(|_| full)?;
        let slot = Slot::idle(descriptor)?;
        self.slots.push(slot).map_err(|_| full)?;
        Ok(id)
    }

    /// Replaces behavior `behavior` (a device slot pushed anew); it becomes idle,
    /// not requested. [`Error::BehaviorBusy`] while it is requested or holds the arm
    /// or an object: cancel it first.
    pub fn replace(&mut self, behavior: u8, descriptor: Descriptor<M, S>) -> Result<(), Error> {
        let index = usize::from(behavior);
        let slot = self.slot_mut(behavior)?;
        if !matches!(slot.phase, Phase::Idle | Phase::Finished) || slot.holds().is_some() {
            return Err(Error::BehaviorBusy { index });
        }
        *slot = Slot::idle(descriptor)?;
        Ok(())
    }

    /// The behaviors, by id.
    pub fn descriptor(&self, behavior: u8) -> Option<&Descriptor<M, S>> {
        self.slots.get(usize::from(behavior)).map(|s| &s.descriptor)
    }

    /// Where `behavior` is.
    pub fn phase(&self, behavior: u8) -> Option<Phase> {
        self.slots.get(usize::from(behavior)).map(|s| s.phase)
    }

    /// The frame `behavior` has in the gripper now.
    pub fn holding(&self, behavior: u8) -> Option<u8> {
        self.slots.get(usize::from(behavior))?.holds()
    }

    /// The behavior holding the arm and its segment.
    pub fn running(&self) -> Option<(u8, u16)> {
        let id = self.active?;
        match self.slots.get(usize::from(id))?.phase {
            Phase::Running { segment } | Phase::Stopping { segment, .. } => Some((id, segment)),
            _ => None,
        }
    }

    /// The latched start `f_0` of `behavior` (the arm's pose when it started).
    pub fn start_pose(&self, behavior: u8) -> Option<Pose> {
        self.slots.get(usize::from(behavior))?.start
    }

    /// Queues `behavior` with `priority` (higher first), or changes its priority. A
    /// behavior that finished with an object in the gripper is refused (it still
    /// holds it): cancel it first, once the object is out.
    pub fn request(&mut self, now: f32, behavior: u8, priority: u8) -> Result<(), Error> {
        let slot = self.slot_mut(behavior)?;
        if slot.phase == Phase::Finished && slot.holds().is_some() {
            let by = slot.descriptor.name.clone();
            let reason = Reason::GripperHeldBy { by };
            self.push_event(now, behavior, 0, EventKind::Refused { reason });
            return Ok(());
        }
        if matches!(slot.phase, Phase::Idle | Phase::Finished) {
            slot.phase = Phase::Queued;
            slot.latched.iter_mut().for_each(|l| *l = None);
            slot.start = None;
            slot.note = None;
            slot.cancel = false;
        }
        slot.priority = priority;
        let order = self.requests;
        self.requests = self.requests.wrapping_add(1);
        let slot = self.slot_mut(behavior)?;
        if slot.phase == Phase::Queued {
            slot.order = order;
        }
        self.push_event(now, behavior, 0, EventKind::Requested { priority });
        Ok(())
    }

    /// Cancels `behavior`: at once when it holds neither the arm nor an object,
    /// otherwise at its next safe point (a boundary with the gripper empty, or the
    /// end of a deceleration with the gripper empty); until then it goes on.
    pub fn cancel(&mut self, now: f32, behavior: u8) -> Result<(), Error> {
        let slot = self.slot_mut(behavior)?;
        let idle = slot.phase == Phase::Idle;
        let running = matches!(slot.phase, Phase::Running { .. } | Phase::Stopping { .. });
        if idle {
            return Ok(());
        }
        if running || slot.holds().is_some() && slot.phase != Phase::Finished {
            slot.cancel = true;
        } else {
            self.retire(now, behavior, EventKind::Cancelled);
        }
        Ok(())
    }

    /// The next event, oldest first.
    pub fn pop_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// Events dropped because the queue was full.
    pub fn dropped_events(&self) -> u32 {
        self.dropped
    }

    /// The objects to adapt `behavior`'s program to, per object frame (order of
    /// `resources.objects`): the latched object, else the one matched in `scene`,
    /// else `None` (adapt with the frame's demonstrated pose: the segments to run
    /// do not depend on it, their conditions hold).
    pub fn objects_for(
        &self,
        behavior: u8,
        scene: &[SceneObject],
    ) -> Result<Vec<Option<SceneObject>, M>, Error> {
        let index = usize::from(behavior);
        let slot = self
            .slots
            .get(index)
            .ok_or(Error::UnknownBehavior { index })?;
        let owner = |k: usize| self.owner(index, scene, k).is_some();
        let config = MatchConfig {
            strict: false,
            ..self.config
        };
        let matched = match_objects(
            &slot.descriptor.resources,
            scene,
            &slot.latched,
            &owner,
            &config,
        )?;
        let mut out = Vec::new();
        for (i, choice) in matched.choices.iter().enumerate() {
            let latched = slot.latched.get(i).cloned().flatten();
            let seen = choice
                .object
                .and_then(|k| scene.get(usize::from(k)))
                .cloned();
            out.push(latched.or(seen))
                .map_err(|_| Error::TooManyFrames { capacity: M })?;
        }
        Ok(out)
    }

    /// One step: `now` (seconds, non-decreasing), the complete current `scene`, and
    /// the arm. Says what the arm does next and pushes the events of the decisions.
    /// Cost: one matching per requested behavior (see [`crate::behavior::matching`]).
    pub fn poll(
        &mut self,
        now: f32,
        scene: &[SceneObject],
        arm: &ArmStatus,
    ) -> Result<Decision, Error> {
        for (object, o) in scene.iter().enumerate() {
            let known = self.slots.iter().any(|s| {
                s.descriptor
                    .resources
                    .objects
                    .iter()
                    .any(|n| n.kind == o.kind)
            });
            if self.config.strict && !known {
                return Err(Error::UnknownObjectKind { object });
            }
        }
        let mut boundary = None;
        if let Some(id) = self.active {
            let phase = self.slot_mut(id)?.phase;
            match (phase, arm.progress) {
                (Phase::Running { segment }, Progress::SegmentDone) => {
                    self.active = None;
                    boundary = self.end_segment(now, id, segment);
                }
                (Phase::Running { segment }, progress) => {
                    let sample = match progress {
                        Progress::InSegment { sample } => sample,
                        _ => self.first_sample(id, segment),
                    };
                    if let Some(lost) = self.lost(id, segment, sample, scene) {
                        let slot = self.slot_mut(id)?;
                        slot.phase = Phase::Stopping { segment, sample };
                        self.push_event(now, id, segment, EventKind::Stopped { lost });
                        return Ok(Decision::Decelerate {
                            behavior: id,
                            segment,
                        });
                    }
                    self.note_waiting(now, scene, id)?;
                    return Ok(Decision::Run {
                        behavior: id,
                        segment,
                        entry: Entry::Continue,
                    });
                }
                (Phase::Stopping { segment, sample }, Progress::Still) => {
                    self.active = None;
                    let slot = self.slot_mut(id)?;
                    slot.phase = Phase::Stopped { segment, sample };
                    slot.disturbed = true;
                    if slot.cancel && slot.holds().is_none() {
                        self.retire(now, id, EventKind::Cancelled);
                    }
                }
                (Phase::Stopping { segment, .. }, _) => {
                    return Ok(Decision::Decelerate {
                        behavior: id,
                        segment,
                    });
                }
                _ => self.active = None,
            }
        }
        self.dispatch(now, scene, arm, boundary)
    }

    /// The segment the running behavior would go straight on into if the caller
    /// reported its segment done now: `Some(next)` when [`Executive::poll`] with
    /// [`Progress::SegmentDone`] would decide [`Decision::Run`] of `next` with
    /// [`Entry::Next`] for it (its condition holds in `scene`, nothing else takes the
    /// arm, it is not cancelled); changes nothing. A caller asks ahead of the
    /// boundary, where the motion would begin to slow for it, so that the arm goes
    /// through it without coming to rest ([`crate::behavior::Conductor`]), and then
    /// reports the segment done there.
    pub fn flows_on(&mut self, scene: &[SceneObject]) -> Result<Option<u16>, Error> {
        let Some(id) = self.active else {
            return Ok(None);
        };
        let slot = self.slot_mut(id)?;
        let Phase::Running { segment } = slot.phase else {
            return Ok(None);
        };
        let next = segment.saturating_add(1);
        if next >= slot.descriptor.machine.len() {
            return Ok(None);
        }
        // As the boundary would leave it (`end_segment`), for `choose` to see.
        slot.phase = Phase::Paused { next };
        let cancelled = slot.cancel && slot.holds().is_none();
        self.active = None;
        let chosen = if cancelled {
            Ok(None)
        } else {
            self.choose(scene, Some(id)).map(|(_, chosen)| chosen)
        };
        self.active = Some(id);
        self.slot_mut(id)?.phase = Phase::Running { segment };
        Ok(chosen?.filter(|&c| c == usize::from(id)).map(|_| next))
    }

    fn slot_mut(&mut self, behavior: u8) -> Result<&mut Slot<M, S>, Error> {
        let index = usize::from(behavior);
        self.slots
            .get_mut(index)
            .ok_or(Error::UnknownBehavior { index })
    }

    fn first_sample(&self, behavior: u8, segment: u16) -> u32 {
        self.descriptor(behavior)
            .and_then(|d| d.machine.state(segment))
            .map_or(0, |s| s.action.first)
    }

    /// The behavior (other than slot `me`) using scene object `k`.
    fn owner(&self, me: usize, scene: &[SceneObject], k: usize) -> Option<&Name> {
        let object = scene.get(k)?;
        self.slots
            .iter()
            .enumerate()
            .find(|(i, s)| *i != me && s.uses(object))
            .map(|(_, s)| &s.descriptor.name)
    }

    /// The behavior (other than slot `me`) with an object in the gripper.
    fn gripper_holder(&self, me: usize) -> Option<&Name> {
        self.slots
            .iter()
            .enumerate()
            .find(|(i, s)| *i != me && s.holds().is_some())
            .map(|(_, s)| &s.descriptor.name)
    }

    /// The first object of running segment `segment` that left the scene (objects in
    /// the gripper at `sample` stay by definition).
    fn lost(&self, id: u8, segment: u16, sample: u32, scene: &[SceneObject]) -> Option<Name> {
        let slot = self.slots.get(usize::from(id))?;
        let d = &slot.descriptor;
        let state = d.machine.state(segment)?;
        state.condition.frames.iter().find_map(|&frame| {
            if d.resources.held_at(sample) == Some(frame) {
                return None;
            }
            let name = slot.latched_name(frame)?;
            let kind = &d.resources.need(frame)?.kind;
            let there = scene.iter().any(|o| o.name == name && o.kind == *kind);
            (!there).then_some(name)
        })
    }

    /// After `segment` of `id` ended: finished, cancelled, or at the boundary (returned).
    fn end_segment(&mut self, now: f32, id: u8, segment: u16) -> Option<u8> {
        let slot = self.slots.get_mut(usize::from(id))?;
        let next = segment.saturating_add(1);
        slot.phase = Phase::Paused { next };
        if next >= slot.descriptor.machine.len() {
            slot.phase = Phase::Finished;
            let holding = slot.holds().and_then(|f| slot.latched_name(f));
            if holding.is_none() {
                slot.latched.iter_mut().for_each(|l| *l = None);
            }
            self.push_event(now, id, segment, EventKind::Finished { holding });
            return None;
        }
        if slot.cancel && slot.holds().is_none() {
            self.retire(now, id, EventKind::Cancelled);
            return None;
        }
        Some(id)
    }

    /// Back to idle, latches released.
    fn retire(&mut self, now: f32, id: u8, kind: EventKind) {
        let Some(slot) = self.slots.get_mut(usize::from(id)) else {
            return;
        };
        let segment = slot.next_segment().unwrap_or(0);
        slot.phase = Phase::Idle;
        slot.cancel = false;
        slot.latched.iter_mut().for_each(|l| *l = None);
        self.push_event(now, id, segment, kind);
    }

    /// Per requested slot waiting for the arm: `None` if not a candidate, else why it
    /// cannot enter its next segment (`Some(None)`: it can).
    fn candidates(&self, scene: &[SceneObject]) -> Result<Verdicts<B>, Error> {
        let mut out = Vec::new();
        let config = MatchConfig {
            strict: false,
            ..self.config
        };
        for (i, slot) in self.slots.iter().enumerate() {
            let verdict = match slot.next_segment() {
                // A behavior cancelled while holding goes on to its next safe point.
                Some(from) => {
                    let owner = |k: usize| self.owner(i, scene, k);
                    let others = Others {
                        gripper: self.gripper_holder(i),
                        owner: &owner,
                    };
                    let r = readiness(
                        &slot.descriptor,
                        scene,
                        &slot.latched,
                        from,
                        slot.holds(),
                        &others,
                        &config,
                    )?;
                    Some(r.now)
                }
                _ => None,
            };
            out.push(verdict)
                .map_err(|_| Error::TooManyBehaviors { capacity: B })?;
        }
        Ok(out)
    }

    /// While `running` runs: report why the others wait.
    fn note_waiting(&mut self, now: f32, scene: &[SceneObject], running: u8) -> Result<(), Error> {
        let verdicts = self.candidates(scene)?;
        let by = self.name(running);
        for (i, verdict) in verdicts.into_iter().enumerate() {
            if let Some(reason) = verdict {
                let reason = reason.unwrap_or(Reason::ArmBusy { by: by.clone() });
                self.refuse(now, i, reason);
            }
        }
        Ok(())
    }

    fn name(&self, id: u8) -> Name {
        self.descriptor(id)
            .map(|d| d.name.clone())
            .unwrap_or_default()
    }

    /// Reports `reason` for slot `i` if it changed.
    fn refuse(&mut self, now: f32, i: usize, reason: Reason) {
        if self
            .slots
            .get(i)
            .is_some_and(|s| s.note.as_ref() == Some(&reason))
        {
            return;
        }
        let kind = EventKind::Refused {
            reason: reason.clone(),
        };
        self.report(now, i, kind, reason);
    }

    /// Pushes `kind` for slot `i` (at its next segment) and remembers `note`.
    fn report(&mut self, now: f32, i: usize, kind: EventKind, note: Reason) {
        let Some(slot) = self.slots.get_mut(i) else {
            return;
        };
        slot.note = Some(note);
        let segment = slot.next_segment().unwrap_or(0);
        let id = u8::try_from(i).unwrap_or(u8::MAX);
        self.push_event(now, id, segment, kind);
    }

    /// Per slot its verdict (as `candidates`) and who takes the arm (`boundary`: the
    /// behavior at a segment boundary, if any).
    fn choose(
        &self,
        scene: &[SceneObject],
        boundary: Option<u8>,
    ) -> Result<(Verdicts<B>, Option<usize>), Error> {
        let verdicts = self.candidates(scene)?;
        let can = |i: usize| matches!(verdicts.get(i), Some(Some(None)));
        // A boundary holding an object is no safe point: that behavior goes on if it can.
        let locked = boundary.filter(|&b| {
            can(usize::from(b))
                && self
                    .slots
                    .get(usize::from(b))
                    .is_some_and(|s| s.holds().is_some())
        });
        let key = |i: usize, s: &Slot<M, S>| {
            let at_boundary = boundary.is_some_and(|b| usize::from(b) == i);
            (s.priority, at_boundary, core::cmp::Reverse(s.order))
        };
        let chosen = self
            .slots
            .iter()
            .enumerate()
            .filter(|(i, _)| can(*i) && locked.is_none_or(|l| usize::from(l) == *i))
            .max_by_key(|(i, s)| key(*i, s))
            .map(|(i, _)| i);
        Ok((verdicts, chosen))
    }

    /// The arm is free (or `boundary` is at a segment boundary): choose who runs.
    fn dispatch(
        &mut self,
        now: f32,
        scene: &[SceneObject],
        arm: &ArmStatus,
        boundary: Option<u8>,
    ) -> Result<Decision, Error> {
        let (verdicts, chosen) = self.choose(scene, boundary)?;
        let chosen_name = chosen
            .and_then(|c| self.slots.get(c))
            .map(|s| s.descriptor.name.clone());
        for (i, verdict) in verdicts.into_iter().enumerate() {
            let Some(reason) = verdict else { continue };
            if Some(i) == chosen {
                continue;
            }
            let at_boundary = boundary.is_some_and(|b| usize::from(b) == i);
            let by = chosen_name.clone().unwrap_or_default();
            // The behavior at the boundary always says why it stops there; the others
            // only when their reason changes.
            match (reason, at_boundary) {
                (None, true) => {
                    let kind = EventKind::Preempted { by: by.clone() };
                    self.report(now, i, kind, Reason::ArmBusy { by });
                }
                (Some(reason), true) => {
                    let kind = EventKind::Paused {
                        reason: reason.clone(),
                    };
                    self.report(now, i, kind, reason);
                }
                (reason, false) => self.refuse(now, i, reason.unwrap_or(Reason::ArmBusy { by })),
            }
        }
        match chosen {
            Some(i) => self.enter(now, scene, arm, i, boundary),
            None => Ok(Decision::Idle),
        }
    }

    /// Slot `i` takes the arm for its next segment.
    fn enter(
        &mut self,
        now: f32,
        scene: &[SceneObject],
        arm: &ArmStatus,
        i: usize,
        boundary: Option<u8>,
    ) -> Result<Decision, Error> {
        let id = u8::try_from(i).map_err(|_| Error::UnknownBehavior { index: i })?;
        let objects = self.objects_for(id, scene)?;
        let slot = self.slot_mut(id)?;
        let segment = slot
            .next_segment()
            .ok_or(Error::UnknownBehavior { index: i })?;
        let (entry, kind) = match slot.phase {
            Phase::Queued => (Entry::Start, EventKind::Started),
            Phase::Stopped { sample, .. } => (
                Entry::Resume {
                    from_sample: sample,
                },
                EventKind::Resumed,
            ),
            _ if boundary == Some(id) => (Entry::Next, EventKind::Entered),
            _ if !slot.disturbed => (Entry::Next, EventKind::Resumed),
            _ => {
                let from_sample = slot
                    .descriptor
                    .machine
                    .state(segment)
                    .map_or(0, |s| s.action.first);
                (Entry::Resume { from_sample }, EventKind::Resumed)
            }
        };
        // Latch the objects of the condition being entered.
        let frames = slot
            .descriptor
            .machine
            .state(segment)
            .map(|s| s.condition.frames.clone())
            .unwrap_or_default();
        for frame in frames {
            let index = slot
                .descriptor
                .resources
                .objects
                .iter()
                .position(|n| n.frame == frame);
            if let Some((latch, object)) =
                index.and_then(|k| slot.latched.get_mut(k).zip(objects.get(k)))
            {
                if latch.is_none() {
                    latch.clone_from(object);
                }
            }
        }
        if slot.start.is_none() {
            slot.start = Some(arm.pose);
        }
        slot.phase = Phase::Running { segment };
        slot.note = None;
        slot.disturbed = false;
        for (j, other) in self.slots.iter_mut().enumerate() {
            if j != i && matches!(other.phase, Phase::Paused { .. } | Phase::Stopped { .. }) {
                other.disturbed = true;
            }
        }
        self.active = Some(id);
        self.push_event(now, id, segment, kind);
        Ok(Decision::Run {
            behavior: id,
            segment,
            entry,
        })
    }

    fn push_event(&mut self, now: f32, id: u8, segment: u16, kind: EventKind) {
        let event = Event {
            t: now,
            behavior: self.name(id),
            segment,
            kind,
        };
        if self.events.is_full() {
            self.events.pop_front();
            self.dropped = self.dropped.saturating_add(1);
        }
        // Room was made above: `push_back` cannot fail.
        let _ = self.events.push_back(event);
    }
}
