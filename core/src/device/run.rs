//! Runs: the adaptation of the loaded program to the scene, the start, scene updates
//! during motion, pause, resume and stop, and the control tick that streams the
//! setpoints, time-scaled within the device's limits ([`TimeScaler`]).

use core::time::Duration;

use embedded_storage::nor_flash::NorFlash;
use heapless::Vec;

use crate::behavior::{chosen_objects, MatchConfig, Resources};
use crate::link::delivery::Instant;
use crate::link::wire::{
    AdaptFault, Event, Limits, ProgramKind, Refusal, RunState, SceneUpdate, StopReason, Telemetry,
    MAX_OBJECTS, MAX_RUN_SECONDS, MAX_TIMED_SCENES,
};
use crate::method::adapt::{adapt, Adaptation};
use crate::method::program::{Program, SceneObject};
use crate::method::reproduce::Setpoint;
use crate::method::timescale::{ScaleStatus, TimeLimits, TimeScaleError, TimeScaler, LOOKAHEAD};
use crate::{AdaptConfig, Pose};

use super::limits::TickMonitor;
use super::{Controller, TickOutput};

pub(super) struct Scene {
    pub(super) tool: Pose,
    pub(super) objects: Vec<SceneObject, MAX_OBJECTS>,
}

pub(super) struct Run {
    pub(super) slot: u8,
    pub(super) kind: ProgramKind,
    pub(super) config: AdaptConfig,
    pub(super) tick: u32,
    pub(super) origin: Instant,
    /// When the paused motion came to rest (`None` while it slows along its path,
    /// and while not paused): the time origin shifts from it on resume.
    pub(super) paused_at: Option<Instant>,
    pub(super) every: u16,
    pub(super) scaler: TimeScaler<LOOKAHEAD>,
    /// Path time (the demonstrated clock) of the last setpoint: where a scene update
    /// takes effect.
    pub(super) path_time: f32,
    pub(super) monitor: TickMonitor,
}

/// The limits the device scales a program's motion to: the program's own peaks
/// ([`TimeLimits::from_demonstration`] at the control rate) capped by the device's
/// speed and acceleration (linear and angular, [`device_caps`]), the rule `teachonce
/// adapt` applies to its options, so
/// that `adapt --rate` with the device's limits writes what the device runs.
pub fn device_time_limits<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
    limits: &Limits,
    rate_hz: f32,
) -> Result<TimeLimits, TimeScaleError> {
    Ok(TimeLimits::from_demonstration(program, rate_hz)?.capped_by(&device_caps(limits)))
}

/// The device's speed, acceleration and jerk limits (linear and angular) as the caps of
/// [`device_time_limits`].
pub fn device_caps(limits: &Limits) -> TimeLimits {
    TimeLimits {
        max_speed: limits.max_speed,
        max_acceleration: limits.max_acceleration,
        max_angular_speed: limits.max_angular_speed,
        max_angular_acceleration: limits.max_angular_acceleration,
        max_jerk: limits.max_jerk,
        max_angular_jerk: limits.max_angular_jerk,
        // The program's own (`capped_by` keeps it).
        blend_time: 0.0,
    }
}

/// The telemetry of control tick `tick`'s setpoint `sp` of the program in `slot`
/// (row 0: the ring of the latest rows numbers it when it keeps it).
pub(super) fn telemetry(tick: u32, sp: &Setpoint, slot: u8) -> Telemetry {
    Telemetry {
        tick,
        t: sp.t,
        pose: sp.pose,
        gripper: sp.gripper,
        segment: sp.segment,
        slot,
        row: 0,
    }
}

fn scale_refusal(e: TimeScaleError) -> Refusal {
    Refusal::Adapt {
        fault: AdaptFault::from_time_scale(e),
    }
}

impl<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
    Controller<F, B, N, M, S>
{
    fn adapt_now(
        &self,
        config: &AdaptConfig,
        kind: ProgramKind,
    ) -> Result<Adaptation<M, S>, Refusal> {
        let p = &self.program;
        let result = match kind {
            ProgramKind::Trajectory => {
                let start = p.frames().first().map_or(Pose::IDENTITY, |f| f.pose);
                adapt(p, &start, &[], config)
            }
            ProgramKind::Program => {
                let scene = self.scene.as_ref().ok_or(Refusal::NoScene)?;
                adapt(p, &scene.tool, &self.chosen(&scene.objects)?, config)
            }
        };
        result
            .map(super::super::method::adapt::Adapted::into_adaptation)
            .map_err(|e| Refusal::Adapt {
                fault: AdaptFault::from_error(e),
            })
    }

    /// The scene's objects for the program's frames, by the host's rule
    /// ([`chosen_objects`]: objects of a kind no frame uses are ignored, a frame
    /// prefers the object of its name). O(m k) and a bounded search.
    fn chosen(&self, objects: &[SceneObject]) -> Result<Vec<SceneObject, M>, Refusal> {
        let fault = |e| Refusal::Adapt {
            fault: AdaptFault::from_error(e),
        };
        // No grasps needed to match: one hold's room.
        let frames = Resources::<M, 1>::of_frames(&self.program).map_err(fault)?;
        chosen_objects::<M, 1, M>(&frames, objects, &MatchConfig::default())
            .map(|(_, chosen)| chosen)
            .map_err(fault)
    }

    /// The scaler for `adaptation` at `rate` Hz, having streamed the whole motion once
    /// so that a path the scaler cannot stream is refused before anything moves
    /// (outside the tick). Bounded: a motion whose least duration within the limits
    /// ([`TimeLimits::least_duration`], O(samples)) or whose streamed one exceeds
    /// [`MAX_RUN_SECONDS`] is refused ([`Refusal::TooLong`]), so the work is at most
    /// `MAX_RUN_SECONDS * rate` ticks whatever the limits.
    fn checked_scaler(
        &self,
        adaptation: &Adaptation<M, S>,
        rate: f32,
    ) -> Result<TimeScaler<LOOKAHEAD>, Refusal> {
        let p = &self.program;
        let limits = device_time_limits(p, &self.limits, rate).map_err(scale_refusal)?;
        let mut scaler = TimeScaler::<LOOKAHEAD>::new(&limits, rate).map_err(scale_refusal)?;
        let too_long = |seconds: f32| Refusal::TooLong {
            seconds,
            limit: MAX_RUN_SECONDS,
        };
        let least = limits
            .least_duration(p, adaptation)
            .map_err(scale_refusal)?;
        if !(least <= MAX_RUN_SECONDS) {
            return Err(too_long(least));
        }
        let budget = libm::ceilf(MAX_RUN_SECONDS * rate) as u32;
        let mut ticks = 0u32;
        while scaler.next(p, adaptation).map_err(scale_refusal)?.status != ScaleStatus::Finished {
            ticks = ticks.saturating_add(1);
            if ticks > budget {
                return Err(too_long(ticks as f32 / rate));
            }
        }
        scaler.reset();
        scaler.prime(p, adaptation).map_err(scale_refusal)?;
        Ok(scaler)
    }

    pub(super) fn start(
        &mut self,
        now: Instant,
        slot: u8,
        every: u16,
        config: AdaptConfig,
    ) -> Result<(), Refusal> {
        if self.moving() || self.watchdog.braking() {
            return Err(Refusal::Busy { state: self.state });
        }
        if self.upload.is_some() {
            return Err(Refusal::Busy { state: self.state });
        }
        let info = self.load(slot)?;
        self.behaviors.run = None;
        let refused = |this: &mut Self, r: Refusal| {
            this.state = RunState::Stopped;
            this.reason = Some(match r {
                Refusal::Limit { violation } => StopReason::Limit(violation),
                Refusal::Adapt { fault } => StopReason::Adapt(fault),
                _ => StopReason::Fault,
            });
            r
        };
        let adaptation = match self.adapt_now(&config, info.kind) {
            Ok(a) => a,
            Err(r @ Refusal::NoScene) => return Err(r),
            Err(r) => return Err(refused(self, r)),
        };
        if let Err(r) = self.check_limits(&adaptation, f32::NEG_INFINITY) {
            return Err(refused(self, r));
        }
        let rate = self.config.control_rate_hz as f32;
        let scaler = match self.checked_scaler(&adaptation, rate) {
            Ok(s) => s,
            Err(r) => return Err(refused(self, r)),
        };
        let p = &self.program;
        let n = p.samples().len();
        let period = if n > 1 {
            p.duration() / (n - 1) as f32
        } else {
            0.0
        };
        let t0 = p.samples().first().map_or(0.0, |s| s.sample.t);
        self.run = Some(Run {
            slot,
            kind: info.kind,
            config,
            tick: 0,
            origin: now,
            paused_at: None,
            every,
            scaler,
            path_time: t0,
            monitor: TickMonitor::new(1.0 / rate, TickMonitor::window_for(period, rate)),
        });
        self.adaptation = Some(adaptation);
        self.telemetry.clear();
        self.arm_watchdog(now);
        self.state = RunState::Running;
        self.reason = None;
        self.last = None;
        Ok(())
    }

    pub(super) fn scene(&mut self, now: Instant, update: SceneUpdate) -> Result<(), Refusal> {
        let _ = now;
        let mut objects: Vec<SceneObject, MAX_OBJECTS> = Vec::new();
        for o in &update.objects {
            // Same capacity on both sides: cannot fail.
            let _ = objects.push(o.scene_object());
        }
        self.scene = Some(Scene {
            tool: update.tool,
            objects,
        });
        // While moving, re-adapt from the current segment on, recomputing only what
        // depends on frames that moved, and check the rest of the motion before it
        // takes effect. In place (a copy is 5 KB and a quarter of the re-adaptation's
        // time on a Cortex-M4F): a refusal stops the run, and a stopped run's
        // adaptation is never read again (a start makes a new one).
        let Some(run) = self.run.as_ref() else {
            return Ok(());
        };
        if !self.moving() || run.kind == ProgramKind::Trajectory {
            return Ok(());
        }
        let config = run.config;
        let from_t = if self.last.is_some() {
            run.path_time
        } else {
            f32::NEG_INFINITY
        };
        let from_segment = self.last.map_or(0, |s| usize::from(s.segment));
        let chosen = match self.scene.as_ref() {
            Some(scene) => self.chosen(&scene.objects).map(|o| (scene.tool, o)),
            None => Err(Refusal::NoScene),
        };
        let updated = match (self.adaptation.as_mut(), chosen) {
            (Some(a), Ok((tool, objects))) => a
                .update(&self.program, &tool, &objects, from_segment)
                .map(|_| ())
                .map_err(|e| Refusal::Adapt {
                    fault: AdaptFault::from_error(e),
                }),
            (Some(_), Err(r)) => Err(r),
            (None, _) => self
                .adapt_now(&config, ProgramKind::Program)
                .map(|a| self.adaptation = Some(a)),
        };
        // The changed path from where the motion is: within the workspace, and
        // reachable from the current speed within the limits.
        let result = updated.and_then(|()| {
            let Some(a) = self.adaptation.as_ref() else {
                return Ok(());
            };
            self.check_limits(a, from_t)?;
            match self.run.as_mut() {
                Some(run) => run.scaler.reload(&self.program, a).map_err(scale_refusal),
                None => Ok(()),
            }
        });
        match result {
            Ok(()) => Ok(()),
            Err(r) => {
                self.state = RunState::Stopped;
                self.reason = Some(match r {
                    Refusal::Limit { violation } => StopReason::Limit(violation),
                    Refusal::Adapt { fault } => StopReason::Adapt(fault),
                    _ => StopReason::Fault,
                });
                Err(r)
            }
        }
    }

    /// Schedules `scene` for run time `at` (applied by the tick that reaches it).
    pub(super) fn schedule(&mut self, at: f32, scene: SceneUpdate) -> Result<(), Refusal> {
        let last = self.timeline.back().map_or(0.0, |(t, _)| *t);
        let after = self.timeline.back().is_none_or(|(t, _)| at > *t);
        if !(at.is_finite() && at >= 0.0 && after) {
            return Err(Refusal::TimelineOrder { at, last });
        }
        self.timeline
            .push_back((at, scene))
            .map_err(|_| Refusal::TimelineFull {
                capacity: u8::try_from(MAX_TIMED_SCENES).unwrap_or(u8::MAX),
            })
    }

    /// Pauses the motion on its path: the time scaler slows it along the path within
    /// the limits to rest at a sample ([`TimeScaler::pause`]); the ticks go on until
    /// then, and stop while it is at rest.
    pub(super) fn pause(&mut self, now: Instant) -> Result<(), Refusal> {
        match (self.state, self.run.as_mut(), self.adaptation.as_ref()) {
            (RunState::Running, Some(run), Some(adaptation)) => {
                run.scaler
                    .pause(&self.program, adaptation)
                    .map_err(scale_refusal)?;
                if run.scaler.at_rest() {
                    run.paused_at = Some(now);
                }
                self.state = RunState::Paused;
                Ok(())
            }
            (state, ..) => Err(Refusal::NotRunning { state }),
        }
    }

    /// Resumes a paused motion: from the speed it has while still slowing, else from
    /// rest where it stopped, the time origin shifted by the time at rest.
    pub(super) fn resume(&mut self, now: Instant) -> Result<(), Refusal> {
        match (self.state, self.run.as_mut(), self.adaptation.as_ref()) {
            (RunState::Paused, Some(run), Some(adaptation)) => {
                run.scaler
                    .resume(&self.program, adaptation)
                    .map_err(scale_refusal)?;
                if let Some(at) = run.paused_at.take() {
                    run.origin = run.origin.plus(now.since(at));
                }
                self.state = RunState::Running;
                Ok(())
            }
            (state, ..) => Err(Refusal::NotRunning { state }),
        }
    }

    /// Whether a paused motion is still slowing to rest along its path.
    pub(super) fn pausing(&self) -> bool {
        self.state == RunState::Paused && self.run.as_ref().is_some_and(|r| r.paused_at.is_none())
    }

    /// Stops the motion: brakes it to rest within the limits (already braking: it
    /// goes on).
    pub(super) fn stop(&mut self, now: Instant) -> Result<(), Refusal> {
        if self.watchdog.braking() {
            return Ok(());
        }
        if !self.moving() {
            return Err(Refusal::NotRunning { state: self.state });
        }
        self.brake_to_rest(now, super::watchdog::BrakeCause::Host);
        Ok(())
    }

    /// When tick `tick` of `run` is due at `rate_hz`.
    fn tick_at(run: &Run, rate_hz: u32, tick: u32) -> Instant {
        let rate = u64::from(rate_hz.max(1));
        run.origin.plus(Duration::from_micros(
            u64::from(tick).saturating_mul(1_000_000) / rate,
        ))
    }

    /// When [`Controller::tick`] is due next (`None`: nothing is running).
    pub fn poll_at(&self) -> Option<Instant> {
        if self.state != RunState::Running && !self.pausing() {
            return self.brake_at();
        }
        if self.behaviors_active() {
            return self.behaviors_poll_at();
        }
        let rate = self.config.control_rate_hz;
        self.run
            .as_ref()
            .map(|run| Self::tick_at(run, rate, run.tick))
    }

    /// Runs the control tick if it is due at `now` (one tick per call: call again
    /// while [`Controller::poll_at`] is not after `now`).
    pub fn tick(&mut self, now: Instant) -> TickOutput {
        let mut out = TickOutput::default();
        let Some(due) = self.poll_at() else {
            return out;
        };
        if now < due {
            return out;
        }
        if self.host_silent(now) {
            self.trip_watchdog(now);
        }
        if self.watchdog.braking() {
            return self.brake_tick();
        }
        if self.behaviors_active() {
            return self.behaviors_tick(now);
        }
        // A scheduled scene due at this tick takes effect before its setpoint; one
        // the motion cannot follow stops it, as the same `Scene` request would.
        let run_time = self
            .run
            .as_ref()
            .map_or(0.0, |r| r.tick as f32 / self.config.control_rate_hz as f32);
        while self.timeline.front().is_some_and(|(at, _)| *at <= run_time) {
            let Some((_, scene)) = self.timeline.pop_front() else {
                break;
            };
            if self.scene(now, scene).is_err() {
                self.timeline.clear();
                let _ = out.events.push(Event::Finished(self.status()));
                return out;
            }
        }
        let (Some(run), Some(adaptation)) = (self.run.as_mut(), self.adaptation.as_ref()) else {
            return out;
        };
        let k = run.tick;
        let (setpoint, last_tick) = match run.scaler.next(&self.program, adaptation) {
            Ok(tick) => {
                run.path_time = tick.path_time;
                (tick.setpoint, tick.status == ScaleStatus::Finished)
            }
            Err(_) => {
                self.state = RunState::Stopped;
                self.reason = Some(StopReason::Fault);
                let _ = out.events.push(Event::Finished(self.status()));
                return out;
            }
        };
        if let Err(v) = run.monitor.check(&setpoint, &self.limits) {
            self.state = RunState::Stopped;
            self.reason = Some(StopReason::Limit(v));
            let _ = out.events.push(Event::Finished(self.status()));
            return out;
        }
        let every = u32::from(run.every);
        if every > 0 && (k % every == 0 || last_tick) {
            let _ = out.events.push(Event::Telemetry(
                self.telemetry.record(telemetry(k, &setpoint, run.slot)),
            ));
        }
        run.tick = k.saturating_add(1);
        self.last = Some(setpoint);
        self.watchdog.observe(&setpoint);
        if last_tick && self.state == RunState::Paused {
            // Come to rest on the path: the ticks stop; the one that did not come is
            // where the time origin shifts from on resume.
            run.paused_at = Some(Self::tick_at(run, self.config.control_rate_hz, run.tick));
        } else if last_tick {
            self.state = RunState::Done;
            let _ = out.events.push(Event::Finished(self.status()));
        }
        out.setpoint = Some(setpoint);
        out
    }

    /// The objects of the current scene (empty before the first).
    pub fn scene_objects(&self) -> &[SceneObject] {
        self.scene.as_ref().map_or(&[], |s| s.objects.as_slice())
    }

    /// Why the last motion stopped, if it did.
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.reason
    }

    /// The limits in force.
    pub fn limits(&self) -> Limits {
        self.limits
    }
}
