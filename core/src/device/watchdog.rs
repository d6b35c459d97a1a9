//! Braking to rest, and the host watchdog. Every stop of a moving arm that the host
//! asks for ([`Request::Stop`]) or the watchdog makes goes through one braking motion
//! ([`Controller::brake_to_rest`]): from the tool's last unfiltered linear speed `v`
//! and angular speed `ω` (the newest two setpoints the time scaler gave its jerk
//! filter), each is reduced by the device's acceleration limit `a` (`α`; lower where
//! the filter's width could not keep the device's jerk limit otherwise,
//! `JerkFilter::acceleration_for`) every control tick along the direction of motion until both are zero, and the
//! result goes on through the same jerk filter ([`crate::method::smooth`], `n`
//! setpoints wide), so braking keeps the jerk limit too; the telemetry goes on at
//! the run's rate, the last row at rest. So the arm is at rest within
//! `max(v / a, ω / α)` plus `n` ticks of the stop, having moved at most `v² / 2a`
//! plus `n` ticks' travel (`v <= max_speed`). With the default limits at 1 kHz
//! (`n = 1`): 31 ms and 24 mm from 1.5 m/s; with the Panda's as `limits --robot
//! panda` sets them (`n = 5`, 12.35 m/s²): 0.136 s and 0.114 m from 1.615 m/s.
//!
//! The watchdog: a start arms it, each [`Request::Heartbeat`] feeds it; when none came
//! for the device's timeout `T`, the motion stops with [`StopReason::Watchdog`] and
//! brakes as above: at rest within `T + max(v / a, ω / α)` (plus a tick) of the last
//! heartbeat (or the start), having moved at most `v T + v² / 2a`. With the default
//! limits and a 500 ms timeout: 0.53 s and 0.77 m at 1.5 m/s, 0.51 s and 0.13 m at
//! 0.25 m/s.
//!
//! [`Request::Heartbeat`]: crate::link::wire::Request::Heartbeat
//! [`Request::Stop`]: crate::link::wire::Request::Stop

use core::time::Duration;

use embedded_storage::nor_flash::NorFlash;
use nalgebra::{UnitQuaternion, Vector3};

use crate::link::delivery::Instant;
use crate::link::wire::{Event, RunState, StopReason};
use crate::method::pose::rotation_between;
use crate::method::reproduce::Setpoint;
use crate::method::smooth::JerkFilter;
use crate::Pose;

use super::{Controller, TickOutput};

/// Why the device brakes to rest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum BrakeCause {
    /// [`Request::Stop`](crate::link::wire::Request::Stop).
    Host,
    /// The host was silent for this long.
    Watchdog { silent: Duration },
}

impl BrakeCause {
    /// The stop reason after braking `ticks` at `rate_hz` over `travelled` metres.
    fn reason(self, ticks: u32, rate_hz: u32, travelled: f32) -> StopReason {
        let braking_ms = millis(Duration::from_micros(
            u64::from(ticks).saturating_mul(1_000_000) / u64::from(rate_hz.max(1)),
        ));
        let braking_mm = (travelled * 1000.0) as u32;
        match self {
            BrakeCause::Host => StopReason::Host {
                braking_ms,
                braking_mm,
            },
            BrakeCause::Watchdog { silent } => StopReason::Watchdog {
                silent_ms: millis(silent),
                braking_ms,
                braking_mm,
            },
        }
    }
}

/// The braking motion of a stop.
#[derive(Clone, Debug)]
struct Brake {
    /// The unfiltered braking motion's last setpoint, before the filter.
    setpoint: Setpoint,
    /// The last setpoint sent (after the filter).
    sent: Setpoint,
    velocity: Vector3<f32>,
    angular: Vector3<f32>,
    /// Deceleration, m/s² and rad/s²: what the scaler planned with.
    deceleration: f32,
    angular_deceleration: f32,
    /// The run's jerk filter, going on.
    filter: JerkFilter,
    started: Instant,
    /// Braking ticks so far.
    ticks: u32,
    travelled: f32,
    cause: BrakeCause,
    /// The run's tick count when braking began (the telemetry's ticks go on from it).
    first_tick: u32,
    /// The run's telemetry rate and slot.
    every: u16,
    slot: u8,
    at_rest: bool,
}

/// The watchdog's state and the braking of the last stop.
#[derive(Clone, Debug, Default)]
pub(super) struct Watchdog {
    /// When the last heartbeat (or the start) came (`None`: not armed).
    fed: Option<Instant>,
    /// The last two setpoints of the motion (for its speed).
    previous: Option<Pose>,
    last: Option<Setpoint>,
    brake: Option<Brake>,
}

impl Watchdog {
    /// Whether the device is braking to a stop.
    pub(super) fn braking(&self) -> bool {
        self.brake.as_ref().is_some_and(|b| !b.at_rest)
    }

    /// Control ticks spent braking in this run.
    pub(super) fn braking_ticks(&self) -> u32 {
        self.brake.as_ref().map_or(0, |b| b.ticks)
    }

    /// Remembers a setpoint of the motion.
    pub(super) fn observe(&mut self, sp: &Setpoint) {
        self.previous = self.last.map(|s| s.pose);
        self.last = Some(*sp);
    }

    /// The tool's linear and angular velocity from the last two setpoints sent.
    fn velocities(&self, rate: f32) -> (Vector3<f32>, Vector3<f32>) {
        match (self.previous, self.last) {
            (Some(prev), Some(last)) => velocities(&prev, &last.pose, rate),
            _ => (Vector3::zeros(), Vector3::zeros()),
        }
    }
}

/// Linear and angular velocity from `prev` to `last`, `1 / rate` apart.
fn velocities(prev: &Pose, last: &Pose, rate: f32) -> (Vector3<f32>, Vector3<f32>) {
    let dp = Vector3::from(last.position) - Vector3::from(prev.position);
    let w = match (prev.try_rotation(), last.try_rotation()) {
        (Ok(q0), Ok(q1)) => rotation_between(&q0, &q1),
        _ => Vector3::zeros(),
    };
    (dp * rate, w * rate)
}

/// `v` reduced by `a dt` along its direction (to zero, not past it).
fn slow_down(v: Vector3<f32>, a: f32, dt: f32) -> Vector3<f32> {
    let speed = v.norm();
    if !(speed > a * dt) {
        return Vector3::zeros();
    }
    v * ((speed - a * dt) / speed)
}

fn millis(d: Duration) -> u32 {
    u32::try_from(d.as_millis()).unwrap_or(u32::MAX)
}

impl<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
    Controller<F, B, N, M, S>
{
    /// A new motion starts at `now`: forgets the last one's and arms the watchdog
    /// (if the device has one), so that a host that never sends a heartbeat is
    /// stopped like one that fell silent.
    pub(super) fn arm_watchdog(&mut self, now: Instant) {
        self.watchdog = Watchdog {
            fed: self.config.watchdog.map(|_| now),
            ..Watchdog::default()
        };
    }

    /// A heartbeat: feeds the watchdog of the running motion; the timeout in
    /// milliseconds (0: no watchdog).
    pub(super) fn heartbeat(&mut self, now: Instant) -> u32 {
        let Some(timeout) = self.config.watchdog else {
            return 0;
        };
        if self.moving() {
            self.watchdog.fed = Some(now);
        }
        millis(timeout)
    }

    /// When the next braking tick is due.
    pub(super) fn brake_at(&self) -> Option<Instant> {
        let brake = self.watchdog.brake.as_ref().filter(|b| !b.at_rest)?;
        let rate = u64::from(self.config.control_rate_hz.max(1));
        Some(brake.started.plus(Duration::from_micros(
            u64::from(brake.ticks).saturating_mul(1_000_000) / rate,
        )))
    }

    /// Whether the host has been silent for longer than the timeout at `now`
    /// (while running with an armed watchdog).
    pub(super) fn host_silent(&self, now: Instant) -> bool {
        match (self.config.watchdog, self.watchdog.fed) {
            (Some(timeout), Some(fed)) => {
                self.state == RunState::Running && now.since(fed) > timeout
            }
            _ => false,
        }
    }

    /// Stops the motion for a silent host and brakes it to rest.
    pub(super) fn trip_watchdog(&mut self, now: Instant) {
        let silent = self
            .watchdog
            .fed
            .map_or(Duration::ZERO, |fed| now.since(fed));
        self.brake_to_rest(now, BrakeCause::Watchdog { silent });
    }

    /// Stops the motion (running or paused) for `cause` and brakes it to rest within
    /// the acceleration limits from the speed it had (a paused one that came to rest
    /// is at rest; one still slowing for its pause brakes from its speed): the
    /// one braking of every stop the host or the watchdog makes. The state is
    /// `Stopped` at once, the reason's braking figures 0 until at rest.
    pub(super) fn brake_to_rest(&mut self, now: Instant, cause: BrakeCause) {
        let rate = self.config.control_rate_hz.max(1);
        let at_rest = self.state == RunState::Paused && !self.pausing();
        let status = self.status();
        let every = self
            .run
            .as_ref()
            .map(|r| r.every)
            .or(self.behaviors.run.as_ref().map(|r| r.every))
            .unwrap_or(0);
        // The scaler's jerk filter goes on (a run's, or the behaviors' segment's);
        // braking at the device's accelerations, as far as that filter keeps the
        // device's jerk limits.
        let scaler = self
            .run
            .as_ref()
            .map(|r| &r.scaler)
            .or_else(|| self.behaviors.run.as_ref().map(|r| r.conductor.scaler()));
        let filter = scaler.map_or_else(|| JerkFilter::new(1, 1), |s| s.filter().clone());
        let h = 1.0 / rate as f32;
        let braking = |a: f32, j: f32| a.min(JerkFilter::acceleration_for(filter.width(), j, h));
        let deceleration = braking(self.limits.max_acceleration, self.limits.max_jerk);
        let angular_deceleration = braking(
            self.limits.max_angular_acceleration,
            self.limits.max_angular_jerk,
        );
        // Unfiltered: the newest setpoint the filter holds, at its velocity.
        let newest = filter.newest().filter(|_| !filter.is_identity());
        let (velocity, angular) = match newest {
            _ if at_rest => (Vector3::zeros(), Vector3::zeros()),
            Some((prev, last)) => velocities(&prev, &last, rate as f32),
            None => self.watchdog.velocities(rate as f32),
        };
        self.watchdog.fed = None;
        // Nothing streamed yet: the arm has not moved.
        self.watchdog.brake = self.watchdog.last.map(|sent| Brake {
            setpoint: match newest {
                Some((_, pose)) => Setpoint { pose, ..sent },
                None => sent,
            },
            sent,
            velocity,
            angular,
            deceleration,
            angular_deceleration,
            filter,
            started: now,
            ticks: 0,
            travelled: 0.0,
            cause,
            first_tick: status.tick,
            every,
            slot: status.slot.unwrap_or(0),
            at_rest: false,
        });
        self.state = RunState::Stopped;
        self.reason = Some(cause.reason(0, rate, 0.0));
    }

    /// One tick of braking: the setpoint and its telemetry, and the end of the
    /// motion once at rest.
    pub(super) fn brake_tick(&mut self) -> TickOutput {
        let mut out = TickOutput::default();
        let rate_hz = self.config.control_rate_hz.max(1);
        let dt = 1.0 / rate_hz as f32;
        let Some(brake) = self.watchdog.brake.as_mut() else {
            return out;
        };
        brake.velocity = slow_down(brake.velocity, brake.deceleration, dt);
        brake.angular = slow_down(brake.angular, brake.angular_deceleration, dt);
        let tick = brake.first_tick.saturating_add(brake.ticks);
        brake.ticks = brake.ticks.saturating_add(1);
        let step = brake.velocity * dt;
        let pose = &mut brake.setpoint.pose;
        for (p, d) in pose.position.iter_mut().zip(step.iter()) {
            *p += d;
        }
        if let Ok(q) = pose.try_rotation() {
            let turned = UnitQuaternion::from_scaled_axis(brake.angular * dt) * q;
            let c = turned.into_inner().coords;
            // nalgebra keeps `i, j, k, w`; poses are scalar first.
            pose.orientation = [c.w, c.x, c.y, c.z];
        }
        let (sp, _) = brake.filter.push(&brake.setpoint, 0.0);
        brake.travelled += Vector3::from(sp.pose.position)
            .metric_distance(&Vector3::from(brake.sent.pose.position));
        brake.sent = sp;
        brake.at_rest =
            brake.velocity.norm() == 0.0 && brake.angular.norm() == 0.0 && brake.filter.at_rest();
        let every = u32::from(brake.every);
        if every > 0 && (tick % every == 0 || brake.at_rest) {
            let row = self
                .telemetry
                .record(super::run::telemetry(tick, &sp, brake.slot));
            let _ = out.events.push(Event::Telemetry(row));
        }
        out.setpoint = Some(sp);
        self.last = Some(sp);
        if brake.at_rest {
            self.reason = Some(brake.cause.reason(brake.ticks, rate_hz, brake.travelled));
            let _ = out.events.push(Event::Finished(self.status()));
        }
        out
    }
}
