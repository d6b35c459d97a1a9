//! The executive driving one arm: the setpoints of the segments it decides, tick by
//! tick, sans-IO and clock-free; the same code in the device controller and in the
//! host's computation of a run (`teachonce run --dry-run`).

use heapless::{Deque, Vec};

use super::{ArmStatus, Decision, Entry, Event, Executive, Progress};
use crate::method::adapt::{adapt, Adaptation};
use crate::method::program::{Program, SceneObject};
use crate::method::reproduce::Setpoint;
use crate::method::timescale::{ScaleStatus, TimeLimits, TimeScaleError, TimeScaler, LOOKAHEAD};
use crate::{interpolate, AdaptConfig, Error, Pose};

/// Below this distance (m) and angle (rad) the arm is at a segment's first setpoint
/// and needs no approach move.
pub const AT_POSE: f32 = 1e-6;

/// Seconds of the run at control tick `tick` (tick 0 at 0 s): the clock of the
/// executive's events, of scheduled scenes and requests, and of the setpoints.
pub fn run_time(tick: u32, rate_hz: u32) -> f32 {
    tick as f32 / rate_hz.max(1) as f32
}

/// The share of an approach done at `u` of its time: `10 u^3 - 15 u^4 + 6 u^5`, from
/// rest to rest with continuous acceleration (so its jerk is bounded, as a real
/// arm's interface wants; the stream's own jerk filter does not see an approach).
fn approach_profile(u: f32) -> f32 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
}

/// What the arm is doing.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Motion {
    /// At rest, holding the last setpoint.
    Hold,
    /// A straight move from `from` to `to` (the first setpoint of the segment),
    /// `ticks` long, at tick `at` of it.
    Approach {
        from: Setpoint,
        to: Setpoint,
        at: u32,
        ticks: u32,
        /// The program sample `to` is.
        begin: u32,
    },
    /// The segment's samples through the time scaler (on through the following
    /// segments when they flow on).
    Stream {
        /// The last sample was sent.
        done: bool,
        /// Decelerating after a lost object: the gripper opening kept meanwhile.
        stopping: Option<f32>,
        /// A setpoint of it was sent.
        started: bool,
    },
}

/// A request scheduled on the run clock.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Scheduled {
    at: f32,
    behavior: u8,
    priority: u8,
}

/// Runs an [`Executive`]'s decisions on one arm, one control tick at a time.
///
/// How a decision becomes motion:
/// - A segment streams samples `first - 1 ..= last` (the boundary sample the arm
///   stands on, then the segment; [`TimeScaler::over`]) within the program's
///   demonstrated peaks capped by the device's limits. Once its end is in the look-ahead
///   window, where the plan would slow for it, and the executive would go straight on
///   into the next segment ([`Executive::flows_on`]), the stream is extended to that
///   segment's end ([`TimeScaler::extend`]) and the boundary reported then: the arm runs
///   through it. Otherwise the segment comes to rest at its end, where the executive
///   decides (go on, pause, give the arm up).
/// - Every entry adapts the behavior's program afresh to its latched start `f_0` and
///   its latched (or matched) objects ([`Executive::objects_for`]); a frame without
///   an object yet keeps its demonstrated pose (the segment entered does not depend
///   on it: its condition holds). Since the executed segments' frames are latched,
///   the new adaptation gives them the same samples, so the next segment starts
///   where the arm stands.
/// - When the arm is not at the segment's first setpoint (another behavior ran, or
///   it stopped mid-segment), an approach move goes there first: a straight line
///   (orientation by slerp) with a quintic profile from rest to rest whose peak
///   speed, acceleration and jerk, linear and angular, are within the same limits
///   (`approach_profile`); the gripper
///   moves along it. An approach is not interrupted.
/// - An object lost mid-segment: [`TimeScaler::stop_soon`], the stream ends at the
///   nearest sample of its look-ahead window ([`LOOKAHEAD`] samples) at which the
///   motion can come to rest within the limits, the gripper kept at its opening when
///   the object was lost (no release mid-air); then the executive hears
///   [`Progress::Still`]. It resumes the segment from the sample at which the object
///   was lost (what it holds is what it held then), an approach taking the arm back
///   there.
/// - While nothing runs no setpoint is produced: the arm holds the last one.
///
/// The arm's pose is taken to be the last setpoint (the simulated arm follows it; a
/// real arm reports its own, which a controller passes in at
/// [`Conductor::new`] and after a stop).
pub struct Conductor<const B: usize, const M: usize, const S: usize, const E: usize> {
    exec: Executive<B, M, S, E>,
    config: AdaptConfig,
    cap: TimeLimits,
    rate_hz: u32,
    scaler: TimeScaler<LOOKAHEAD>,
    adaptation: Option<Adaptation<M, S>>,
    limits: TimeLimits,
    motion: Motion,
    decision: Decision,
    arm: Setpoint,
    tick: u32,
    scheduled: Deque<Scheduled, B>,
}

impl<const B: usize, const M: usize, const S: usize, const E: usize> Conductor<B, M, S, E> {
    /// A conductor at control rate `rate_hz` adapting with `config`, scaling time
    /// within each program's demonstrated peaks capped by `cap`, the arm at `arm`
    /// with the gripper at `gripper`.
    pub fn new(
        exec: Executive<B, M, S, E>,
        config: AdaptConfig,
        cap: TimeLimits,
        rate_hz: u32,
        arm: Pose,
        gripper: f32,
    ) -> Result<Self, TimeScaleError> {
        let rate = rate_hz as f32;
        Ok(Conductor {
            exec,
            config,
            cap,
            rate_hz,
            scaler: TimeScaler::new(&cap, rate)?,
            adaptation: None,
            limits: cap,
            motion: Motion::Hold,
            decision: Decision::Idle,
            arm: Setpoint {
                t: 0.0,
                pose: arm,
                gripper,
                segment: 0,
            },
            tick: 0,
            scheduled: Deque::new(),
        })
    }

    /// The executive.
    pub fn executive(&self) -> &Executive<B, M, S, E> {
        &self.exec
    }

    /// The executive, e.g. to cancel a behavior.
    pub fn executive_mut(&mut self) -> &mut Executive<B, M, S, E> {
        &mut self.exec
    }

    /// The time scaler of the current segment (its limits and jerk filter).
    pub fn scaler(&self) -> &TimeScaler<LOOKAHEAD> {
        &self.scaler
    }

    /// Control ticks run.
    pub fn ticks(&self) -> u32 {
        self.tick
    }

    /// Seconds of the run now.
    pub fn now(&self) -> f32 {
        run_time(self.tick, self.rate_hz)
    }

    /// Requests `behavior` with `priority` when the run clock reaches `at` seconds
    /// (at the first tick that reaches it, before its decision), so that a request
    /// sent ahead plays the same way every time. [`Error::TooManyBehaviors`] when
    /// `B` requests wait.
    pub fn request_at(&mut self, at: f32, behavior: u8, priority: u8) -> Result<(), Error> {
        let full = Error::TooManyBehaviors { capacity: B };
        let entry = Scheduled {
            at,
            behavior,
            priority,
        };
        // Kept in time order, equal times in the order requested.
        let mut sorted: Vec<Scheduled, B> = Vec::new();
        let mut placed = false;
        while let Some(s) = self.scheduled.pop_front() {
            if !placed && s.at > at {
                sorted.push(entry).map_err(|_| full)?;
                placed = true;
            }
            sorted.push(s).map_err(|_| full)?;
        }
        if !placed {
            sorted.push(entry).map_err(|_| full)?;
        }
        for s in sorted {
            self.scheduled.push_back(s).map_err(|_| full)?;
        }
        Ok(())
    }

    /// Requests scheduled and not yet due.
    pub fn scheduled(&self) -> usize {
        self.scheduled.len()
    }

    /// The next event of the executive, oldest first.
    pub fn pop_event(&mut self) -> Option<Event> {
        self.exec.pop_event()
    }

    /// Whether nothing moves and nothing will without a new scene or request: the
    /// executive decided [`Decision::Idle`] with the arm at rest (every requested
    /// behavior finished or waits) and no request is scheduled.
    pub fn quiescent(&self) -> bool {
        self.decision == Decision::Idle && self.motion == Motion::Hold && self.scheduled.is_empty()
    }

    /// The first half of a tick: applies the requests due, tells the executive where
    /// the arm is, and returns the behavior whose program [`Conductor::advance`]
    /// needs (`None`: none).
    pub fn decide(&mut self, scene: &[SceneObject]) -> Result<Option<u8>, Error> {
        let now = self.now();
        while let Some(s) = self.scheduled.front().copied() {
            if s.at > now {
                break;
            }
            let _ = self.scheduled.pop_front();
            self.exec.request(now, s.behavior, s.priority)?;
        }
        let progress = match self.motion {
            Motion::Hold => Progress::Still,
            Motion::Approach { begin, .. } => Progress::InSegment { sample: begin },
            Motion::Stream {
                done: true,
                stopping: None,
                ..
            } => Progress::SegmentDone,
            Motion::Stream { done: true, .. } => Progress::Still,
            Motion::Stream { .. } => Progress::InSegment {
                sample: u32::try_from(self.scaler.sample()).unwrap_or(u32::MAX),
            },
        };
        let arm = ArmStatus {
            pose: self.arm.pose,
            progress,
        };
        self.decision = self.exec.poll(now, scene, &arm)?;
        Ok(match self.decision {
            Decision::Idle => None,
            Decision::Run { behavior, .. } | Decision::Decelerate { behavior, .. } => {
                Some(behavior)
            }
        })
    }

    /// The second half of a tick: the setpoint of the decision (`None`: hold the
    /// last one). `program` is the program of the behavior [`Conductor::decide`]
    /// named, as pushed (the one its descriptor was made of).
    pub fn advance<const N: usize>(
        &mut self,
        program: &Program<N, M, S>,
        scene: &[SceneObject],
    ) -> Result<Option<Setpoint>, TimeScaleError> {
        let out = match self.decision {
            Decision::Idle => {
                self.motion = Motion::Hold;
                None
            }
            Decision::Run {
                behavior,
                segment,
                entry,
            } => {
                let segment = if entry == Entry::Continue {
                    self.flow(program, behavior, segment, scene)?
                } else {
                    self.enter(program, behavior, segment, entry, scene)?;
                    segment
                };
                self.motion_tick(program, segment)?
            }
            Decision::Decelerate { segment, .. } => {
                if let Motion::Stream {
                    done,
                    stopping: stopping @ None,
                    started,
                } = &mut self.motion
                {
                    *stopping = Some(self.arm.gripper);
                    if *started {
                        self.scaler.stop_soon();
                    } else {
                        // Still at rest on its first setpoint.
                        *done = true;
                    }
                }
                self.motion_tick(program, segment)?
            }
        };
        self.tick = self.tick.saturating_add(1);
        Ok(out)
    }

    /// The objects to adapt behavior `b`'s program to, one per object frame: the
    /// latched or matched object, else the frame's demonstrated object (named as the
    /// frame, so that [`adapt`] gives it that frame).
    fn objects<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        b: u8,
        scene: &[SceneObject],
    ) -> Result<Vec<SceneObject, M>, Error> {
        let index = usize::from(b);
        let d = self
            .exec
            .descriptor(b)
            .ok_or(Error::UnknownBehavior { index })?;
        let chosen = self.exec.objects_for(b, scene)?;
        let mut out = Vec::new();
        for (need, object) in d.resources.objects.iter().zip(chosen) {
            let frame =
                program
                    .frames()
                    .get(usize::from(need.frame))
                    .ok_or(Error::MissingObject {
                        frame: usize::from(need.frame),
                    })?;
            let mut o = object.unwrap_or(SceneObject {
                name: frame.name.clone(),
                kind: frame.kind.clone(),
                pose: frame.pose,
                radius: frame.radius,
                d_max: None,
                d_blend: None,
            });
            o.name.clone_from(&frame.name);
            out.push(o)
                .map_err(|_| Error::TooManyFrames { capacity: M })?;
        }
        Ok(out)
    }

    /// Adapts for the entry into `segment` and plans its motion.
    fn enter<const N: usize>(
        &mut self,
        program: &Program<N, M, S>,
        b: u8,
        segment: u16,
        entry: Entry,
        scene: &[SceneObject],
    ) -> Result<(), TimeScaleError> {
        let index = usize::from(b);
        let action = self
            .exec
            .descriptor(b)
            .and_then(|d| d.machine.state(segment))
            .map(|s| s.action)
            .ok_or(Error::UnknownBehavior { index })?;
        let start = self.exec.start_pose(b).unwrap_or(self.arm.pose);
        let objects = self.objects(program, b, scene)?;
        let adaptation = adapt(program, &start, &objects, &self.config)?.into_adaptation();
        let rate = self.rate_hz as f32;
        self.limits = TimeLimits::from_demonstration(program, rate)?.capped_by(&self.cap);
        self.scaler = TimeScaler::new(&self.limits, rate)?;
        let begin = match entry {
            Entry::Resume { from_sample } if from_sample > action.first => from_sample,
            _ if segment > 0 => action.first.saturating_sub(1),
            _ => action.first,
        };
        self.scaler.over(begin as usize, action.last as usize);
        let to = adaptation.sample(program, begin as usize)?;
        self.adaptation = Some(adaptation);
        let ticks = self.approach_ticks(&to.pose);
        self.motion = match ticks {
            0 => Motion::Stream {
                done: false,
                stopping: None,
                started: false,
            },
            ticks => Motion::Approach {
                from: self.arm,
                to,
                at: 0,
                ticks,
                begin,
            },
        };
        Ok(())
    }

    /// Once the end of running `segment` is in the time scaler's look-ahead window
    /// (where the motion would begin to slow for it): when the executive would go
    /// straight on into the next segment ([`Executive::flows_on`]), re-adapts for it
    /// (as an entry does), extends the stream to its end and reports the boundary to
    /// the executive now, so that the arm runs through it without coming to rest.
    /// Returns the segment the stream is in (the next one from then on). Otherwise, or
    /// when the extended path cannot be kept within the limits from the current
    /// speed, nothing changes: asked again next tick, the segment comes to rest at
    /// its end if nothing changes.
    fn flow<const N: usize>(
        &mut self,
        program: &Program<N, M, S>,
        b: u8,
        segment: u16,
        scene: &[SceneObject],
    ) -> Result<u16, TimeScaleError> {
        let streaming = Motion::Stream {
            done: false,
            stopping: None,
            started: true,
        };
        if self.motion != streaming || !self.scaler.end_in_view() {
            return Ok(segment);
        }
        let Some(next) = self.exec.flows_on(scene)? else {
            return Ok(segment);
        };
        let index = usize::from(b);
        let last = self
            .exec
            .descriptor(b)
            .and_then(|d| d.machine.state(next))
            .map(|s| s.action.last)
            .ok_or(Error::UnknownBehavior { index })?;
        let start = self.exec.start_pose(b).unwrap_or(self.arm.pose);
        let objects = self.objects(program, b, scene)?;
        let adaptation = adapt(program, &start, &objects, &self.config)?.into_adaptation();
        match self.scaler.extend(last as usize, program, &adaptation) {
            Ok(true) => {}
            Ok(false) | Err(TimeScaleError::CannotSlowInTime { .. }) => return Ok(segment),
            Err(e) => return Err(e),
        }
        self.adaptation = Some(adaptation);
        let boundary = ArmStatus {
            pose: self.arm.pose,
            progress: Progress::SegmentDone,
        };
        self.decision = self.exec.poll(self.now(), scene, &boundary)?;
        let entered = Decision::Run {
            behavior: b,
            segment: next,
            entry: Entry::Next,
        };
        if self.decision == entered {
            Ok(next)
        } else {
            // `flows_on` said what this poll decides: not reached.
            Err(Error::UnknownBehavior { index }.into())
        }
    }

    /// Ticks of an approach from the arm to `to` (0: already there): the profile
    /// [`approach_profile`] peaks at speed `1.875 d / T`, acceleration
    /// `5.7735 d / T^2` and jerk `60 d / T^3` for a distance `d` in `T` seconds,
    /// linear and angular.
    fn approach_ticks(&self, to: &Pose) -> u32 {
        let from = &self.arm.pose;
        let d = (to.point() - from.point()).norm();
        let angle = match (from.try_rotation(), to.try_rotation()) {
            (Ok(a), Ok(b)) => a.angle_to(&b),
            _ => 0.0,
        };
        if d <= AT_POSE && angle <= AT_POSE {
            return 0;
        }
        let l = &self.limits;
        let need = |x: f32, v: f32, a: f32, j: f32| {
            let by_speed = if v.is_finite() { 1.875 * x / v } else { 0.0 };
            let by_acceleration = if a.is_finite() {
                libm::sqrtf(5.7735 * x / a)
            } else {
                0.0
            };
            let by_jerk = if j.is_finite() {
                libm::cbrtf(60.0 * x / j)
            } else {
                0.0
            };
            by_speed.max(by_acceleration).max(by_jerk)
        };
        let seconds = need(d, l.max_speed, l.max_acceleration, l.max_jerk).max(need(
            angle,
            l.max_angular_speed,
            l.max_angular_acceleration,
            l.max_angular_jerk,
        ));
        let ticks = libm::ceilf(seconds * self.rate_hz as f32);
        if ticks.is_finite() && ticks >= 1.0 {
            ticks as u32
        } else {
            1
        }
    }

    /// The setpoint of this tick of the current motion.
    fn motion_tick<const N: usize>(
        &mut self,
        program: &Program<N, M, S>,
        segment: u16,
    ) -> Result<Option<Setpoint>, TimeScaleError> {
        // A stream's setpoints carry the segment of the path they are on (through a
        // boundary run without rest, the previous one until it is passed).
        let mut setpoint = match &mut self.motion {
            Motion::Hold => return Ok(None),
            Motion::Approach {
                from,
                to,
                at,
                ticks,
                ..
            } => {
                *at = at.saturating_add(1);
                let s = approach_profile(*at as f32 / *ticks as f32);
                let sp = Setpoint {
                    t: 0.0,
                    pose: interpolate(&from.pose, &to.pose, s),
                    gripper: from.gripper + (to.gripper - from.gripper) * s,
                    segment,
                };
                if *at >= *ticks {
                    self.motion = Motion::Stream {
                        done: false,
                        stopping: None,
                        started: false,
                    };
                }
                sp
            }
            Motion::Stream { done: true, .. } => return Ok(None),
            Motion::Stream {
                done,
                stopping,
                started,
            } => {
                *started = true;
                let adaptation = self
                    .adaptation
                    .as_ref()
                    .ok_or(Error::CorruptProgram { at: 0 })?;
                let tick = self.scaler.next(program, adaptation)?;
                *done = tick.status == ScaleStatus::Finished;
                let mut sp = tick.setpoint;
                if let Some(g) = stopping {
                    sp.gripper = *g;
                }
                sp
            }
        };
        setpoint.t = self.now();
        self.arm = setpoint;
        Ok(Some(setpoint))
    }
}
