//! Behaviors on the device: the executive ([`Conductor`]) over the slots that hold
//! named programs. Requests are queued on the run clock ([`Request::QueueBehavior`]),
//! [`Request::StartBehaviors`] starts the clock; every control tick applies the
//! scenes and requests due, lets the executive decide, loads the program of the
//! behavior it names from its slot (when another is in RAM), and streams its
//! setpoint through the same tick monitor as a plain run. The run ends when the
//! executive is quiescent and no scene is scheduled: every requested behavior
//! finished, or waits for what nothing scheduled brings.
//!
//! [`Request::QueueBehavior`]: crate::link::wire::Request::QueueBehavior
//! [`Request::StartBehaviors`]: crate::link::wire::Request::StartBehaviors

use core::time::Duration;

use embedded_storage::nor_flash::NorFlash;
use heapless::Vec;

use crate::behavior::{run_time, Conductor, Descriptor, Executive, GraspConfig, MatchConfig};
use crate::link::delivery::Instant;
use crate::link::wire::{AdaptFault, Event, ProgramInfo, Refusal, RunState, StopReason};
use crate::method::program::Program;
use crate::method::timescale::TimeLimits;
use crate::AdaptConfig;

use super::limits::TickMonitor;
use super::run::Scene;
use super::{Controller, TickOutput};

/// Most behaviors the device's executive keeps (and requests it schedules).
pub const MAX_BEHAVIORS: usize = 8;
/// Executive events kept between two ticks.
pub const EXECUTIVE_EVENTS: usize = 16;

/// The executive of a device with programs of `M` frames and `S` segments.
pub type DeviceConductor<const M: usize, const S: usize> =
    Conductor<MAX_BEHAVIORS, M, S, EXECUTIVE_EVENTS>;

/// A request queued before the start.
#[derive(Clone, Copy, Debug)]
struct Queued {
    slot: u8,
    priority: Option<u8>,
    at: f32,
}

/// A behaviors run in progress.
pub(super) struct BehaviorRun<const M: usize, const S: usize> {
    pub(super) conductor: DeviceConductor<M, S>,
    origin: Instant,
    pub(super) every: u16,
    monitor: TickMonitor,
    /// The slot of the last setpoint's behavior.
    pub(super) slot: Option<u8>,
}

/// The device's behaviors: requests queued before the start, the run, the slot of
/// every behavior the executive knows (by id).
#[derive(Default)]
pub(super) struct Behaviors<const M: usize, const S: usize> {
    queued: Vec<Queued, MAX_BEHAVIORS>,
    pub(super) run: Option<BehaviorRun<M, S>>,
    slots: Vec<u8, MAX_BEHAVIORS>,
}

fn stop_reason(e: crate::TimeScaleError) -> StopReason {
    match e {
        crate::TimeScaleError::Path(e) => StopReason::Adapt(AdaptFault::from_error(e)),
        e => StopReason::Adapt(AdaptFault::from_time_scale(e)),
    }
}

fn objects_of(scene: &Option<Scene>) -> &[crate::SceneObject] {
    scene.as_ref().map_or(&[], |s| s.objects.as_slice())
}

fn too_many() -> Refusal {
    Refusal::TooManyBehaviors {
        capacity: MAX_BEHAVIORS as u8,
    }
}

impl<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
    Controller<F, B, N, M, S>
{
    /// Whether a behaviors run is in progress (running or ended).
    pub(super) fn behaviors_active(&self) -> bool {
        self.behaviors.run.is_some()
    }

    /// [`Request::QueueBehavior`](crate::link::wire::Request::QueueBehavior).
    pub(super) fn queue_behavior(
        &mut self,
        slot: u8,
        priority: Option<u8>,
        at: f32,
    ) -> Result<(), Refusal> {
        self.check_slot(slot)?;
        if self.upload.is_some() {
            return Err(Refusal::Busy { state: self.state });
        }
        let running = self.behaviors.run.is_some() && self.state == RunState::Running;
        if !running {
            // A queue belongs to the run to come: one that ended is forgotten.
            if self.behaviors.run.take().is_some() {
                self.behaviors.queued.clear();
            }
            let info = self.slot_info(slot)?.ok_or(Refusal::EmptySlot { slot })?;
            if info.behavior.is_none() {
                return Err(Refusal::NotABehavior { slot });
            }
            return self
                .behaviors
                .queued
                .push(Queued { slot, priority, at })
                .map_err(|_| too_many());
        }
        let (id, pushed) = self.behavior_id(slot)?;
        let run = self
            .behaviors
            .run
            .as_mut()
            .ok_or(Refusal::NotRunning { state: self.state })?;
        let now = run.conductor.now();
        run.conductor
            .request_at(at.max(now), id, priority.unwrap_or(pushed))
            .map_err(|_| too_many())
    }

    /// [`Request::CancelBehavior`](crate::link::wire::Request::CancelBehavior).
    pub(super) fn cancel_behavior(&mut self, slot: u8) -> Result<(), Refusal> {
        self.check_slot(slot)?;
        self.behaviors.queued.retain(|q| q.slot != slot);
        let id = self.behaviors.slots.iter().position(|s| *s == slot);
        if let (Some(run), Some(id)) = (self.behaviors.run.as_mut(), id) {
            let now = run.conductor.now();
            let id = u8::try_from(id).map_err(|_| too_many())?;
            let _ = run.conductor.executive_mut().cancel(now, id);
        }
        Ok(())
    }

    /// The executive's id of the behavior in `slot` (added from its program when it
    /// is new) and the priority it was pushed with. Loads the slot's program.
    fn behavior_id(&mut self, slot: u8) -> Result<(u8, u8), Refusal> {
        let info: ProgramInfo = self.load(slot)?;
        let tag = info.behavior.ok_or(Refusal::NotABehavior { slot })?;
        if let Some(id) = self.behaviors.slots.iter().position(|s| *s == slot) {
            return Ok((u8::try_from(id).map_err(|_| too_many())?, tag.priority));
        }
        let descriptor =
            Descriptor::of(tag.name, &self.program, &GraspConfig::default()).map_err(|e| {
                Refusal::Adapt {
                    fault: AdaptFault::from_error(e),
                }
            })?;
        let run = self
            .behaviors
            .run
            .as_mut()
            .ok_or(Refusal::NotRunning { state: self.state })?;
        let id = run
            .conductor
            .executive_mut()
            .add(descriptor)
            .map_err(|_| too_many())?;
        self.behaviors.slots.push(slot).map_err(|_| too_many())?;
        Ok((id, tag.priority))
    }

    /// [`Request::StartBehaviors`](crate::link::wire::Request::StartBehaviors).
    pub(super) fn start_behaviors(
        &mut self,
        now: Instant,
        every: u16,
        config: AdaptConfig,
    ) -> Result<(), Refusal> {
        if self.moving() || self.watchdog.braking() || self.upload.is_some() {
            return Err(Refusal::Busy { state: self.state });
        }
        let (tool, gripper) = match (self.scene.as_ref(), self.last) {
            (Some(scene), _) => (scene.tool, self.last.map_or(0.0, |s| s.gripper)),
            (None, _) => return Err(Refusal::NoScene),
        };
        let cap = TimeLimits {
            max_speed: self.limits.max_speed,
            max_acceleration: self.limits.max_acceleration,
            max_jerk: self.limits.max_jerk,
            ..TimeLimits::UNLIMITED
        };
        let rate = self.config.control_rate_hz;
        let conductor = Conductor::new(
            Executive::new(MatchConfig::default()),
            config,
            cap,
            rate,
            tool,
            gripper,
        )
        .map_err(|e| Refusal::Adapt {
            fault: AdaptFault::from_time_scale(e),
        })?;
        self.run = None;
        self.behaviors.slots.clear();
        self.behaviors.run = Some(BehaviorRun {
            conductor,
            origin: now,
            every,
            monitor: TickMonitor::new(1.0 / rate as f32, 1),
            slot: None,
        });
        let queued = core::mem::take(&mut self.behaviors.queued);
        for q in queued {
            let (id, pushed) = match self.behavior_id(q.slot) {
                Ok(found) => found,
                Err(r) => {
                    self.behaviors.run = None;
                    return Err(r);
                }
            };
            if let Some(run) = self.behaviors.run.as_mut() {
                run.conductor
                    .request_at(q.at, id, q.priority.unwrap_or(pushed))
                    .map_err(|_| too_many())?;
            }
        }
        self.telemetry.clear();
        self.arm_watchdog(now);
        self.state = RunState::Running;
        self.reason = None;
        self.last = None;
        Ok(())
    }

    /// When the behaviors' next tick is due.
    pub(super) fn behaviors_poll_at(&self) -> Option<Instant> {
        let run = self.behaviors.run.as_ref()?;
        if self.state != RunState::Running {
            return None;
        }
        let rate = u64::from(self.config.control_rate_hz.max(1));
        let tick = u64::from(run.conductor.ticks());
        Some(
            run.origin
                .plus(Duration::from_micros(tick.saturating_mul(1_000_000) / rate)),
        )
    }

    /// Control ticks of the behaviors run.
    pub(super) fn behaviors_ticks(&self) -> Option<u32> {
        self.behaviors.run.as_ref().map(|r| r.conductor.ticks())
    }

    /// Ends the run with `reason` (`None`: done).
    fn end_behaviors(&mut self, reason: Option<StopReason>, out: &mut TickOutput) {
        self.state = if reason.is_some() {
            RunState::Stopped
        } else {
            RunState::Done
        };
        self.reason = reason;
        let _ = out.events.push(Event::Finished(self.status()));
    }

    /// One control tick of the behaviors run (due: [`Controller::poll_at`]).
    pub(super) fn behaviors_tick(&mut self, now: Instant) -> TickOutput {
        let mut out = TickOutput::default();
        let Some(tick) = self.behaviors_ticks() else {
            return out;
        };
        let rate = self.config.control_rate_hz;
        let t = run_time(tick, rate);
        while self.timeline.front().is_some_and(|(at, _)| *at <= t) {
            if let Some((_, scene)) = self.timeline.pop_front() {
                // With no plain run in progress this only replaces the scene.
                let _ = self.scene(now, scene);
            }
        }
        let objects = objects_of(&self.scene);
        let Some(run) = self.behaviors.run.as_mut() else {
            return out;
        };
        let wanted = match run.conductor.decide(objects) {
            Ok(w) => w,
            Err(e) => {
                let reason = StopReason::Adapt(AdaptFault::from_error(e));
                self.end_behaviors(Some(reason), &mut out);
                return out;
            }
        };
        let slot = wanted.and_then(|b| self.behaviors.slots.get(usize::from(b)).copied());
        // Uploads are refused while running: the slot in RAM is still current.
        let in_ram = self.loaded.map(|(s, _)| s);
        if let Some(slot) = slot.filter(|s| Some(*s) != in_ram) {
            if self.load(slot).is_err() {
                self.end_behaviors(Some(StopReason::Fault), &mut out);
                return out;
            }
        }
        let objects = objects_of(&self.scene);
        let Some(run) = self.behaviors.run.as_mut() else {
            return out;
        };
        let program: &Program<N, M, S> = &self.program;
        let setpoint = match run.conductor.advance(program, objects) {
            Ok(sp) => sp,
            Err(e) => {
                self.end_behaviors(Some(stop_reason(e)), &mut out);
                return out;
            }
        };
        // Room for a telemetry and the end of the run; the rest waits for the next tick.
        let mut drained = false;
        while out.events.len() + 2 < out.events.capacity() {
            match run.conductor.pop_event() {
                Some(e) => {
                    let _ = out.events.push(Event::Behavior(e));
                }
                None => {
                    drained = true;
                    break;
                }
            }
        }
        let quiescent = run.conductor.quiescent() && self.timeline.is_empty();
        if let Some(sp) = setpoint {
            if let Err(v) = run.monitor.check(&sp, &self.limits) {
                self.end_behaviors(Some(StopReason::Limit(v)), &mut out);
                return out;
            }
            run.slot = slot;
            let every = u32::from(run.every);
            if every > 0 && tick % every == 0 {
                let _ = out.events.push(Event::Telemetry(
                    self.telemetry
                        .record(super::run::telemetry(tick, &sp, slot.unwrap_or(0))),
                ));
            }
            self.last = Some(sp);
            // The watchdog brakes from the behaviors' motion as from a program's.
            self.watchdog.observe(&sp);
        }
        out.setpoint = setpoint;
        if quiescent && drained {
            self.end_behaviors(None, &mut out);
        }
        out
    }
}
