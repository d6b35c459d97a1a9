//! The host watchdog: while a motion runs, a [`Request::Heartbeat`] arms it and each
//! one feeds it; when none came for the device's timeout `T`, the motion stops with
//! [`StopReason::Watchdog`] and the device brakes: from the tool's last linear speed
//! `v` and angular speed `ω`, each is reduced by the limits' acceleration every
//! control tick along the direction of motion until both are zero. So the arm is at
//! rest within `T + max(v / a, ω / α)` (plus a tick) of the last heartbeat, having
//! moved at most `v T + v² / 2a` (`v <= max_speed`). With the default limits and a
//! 500 ms timeout: 0.53 s and 0.77 m at 1.5 m/s, 0.27 s and 0.13 m at 0.25 m/s.
//!
//! [`Request::Heartbeat`]: crate::link::wire::Request::Heartbeat

use core::time::Duration;

use embedded_storage::nor_flash::NorFlash;
use nalgebra::{UnitQuaternion, Vector3};

use crate::link::delivery::Instant;
use crate::link::wire::{Event, Limits, RunState, StopReason};
use crate::method::pose::rotation_between;
use crate::method::reproduce::Setpoint;
use crate::Pose;

use super::{Controller, TickOutput};

/// The braking motion after the host fell silent.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Brake {
    setpoint: Setpoint,
    velocity: Vector3<f32>,
    angular: Vector3<f32>,
    started: Instant,
    ticks: u32,
    travelled: f32,
    silent: Duration,
}

/// The watchdog's state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct Watchdog {
    /// When the last heartbeat came (`None`: not armed).
    fed: Option<Instant>,
    /// The last two setpoints of the motion (for its speed).
    previous: Option<Pose>,
    last: Option<Setpoint>,
    brake: Option<Brake>,
}

impl Watchdog {
    /// Forgets everything (a new motion).
    pub(super) fn reset(&mut self) {
        *self = Watchdog::default();
    }

    /// Whether the device is braking to a stop.
    pub(super) fn braking(&self) -> bool {
        self.brake.is_some()
    }

    /// Remembers a setpoint of the motion.
    pub(super) fn observe(&mut self, sp: &Setpoint) {
        self.previous = self.last.map(|s| s.pose);
        self.last = Some(*sp);
    }

    fn start_braking(&mut self, now: Instant, rate: f32) -> Option<Duration> {
        let fed = self.fed?;
        let last = self.last?;
        let (velocity, angular) = match (self.previous, last.pose.try_rotation()) {
            (Some(prev), Ok(q1)) => {
                let dp = Vector3::from(last.pose.position) - Vector3::from(prev.position);
                let w = prev
                    .try_rotation()
                    .map_or(Vector3::zeros(), |q0| rotation_between(&q0, &q1));
                (dp * rate, w * rate)
            }
            _ => (Vector3::zeros(), Vector3::zeros()),
        };
        let silent = now.since(fed);
        self.brake = Some(Brake {
            setpoint: last,
            velocity,
            angular,
            started: now,
            ticks: 0,
            travelled: 0.0,
            silent,
        });
        self.fed = None;
        Some(silent)
    }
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
    /// A heartbeat: arms or feeds the watchdog of the running motion; the timeout in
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
        let brake = self.watchdog.brake.as_ref()?;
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

    /// Stops the motion for a silent host and starts braking.
    pub(super) fn trip_watchdog(&mut self, now: Instant) {
        let rate = self.config.control_rate_hz.max(1) as f32;
        let silent = self.watchdog.start_braking(now, rate).unwrap_or_default();
        self.state = RunState::Stopped;
        self.reason = Some(StopReason::Watchdog {
            silent_ms: millis(silent),
            braking_ms: 0,
            braking_mm: 0,
        });
    }

    /// One tick of braking: the setpoint, and the end of the motion once at rest.
    pub(super) fn brake_tick(&mut self) -> TickOutput {
        let mut out = TickOutput::default();
        let rate = self.config.control_rate_hz.max(1) as f32;
        let dt = 1.0 / rate;
        let Limits {
            max_acceleration,
            max_angular_acceleration,
            ..
        } = self.limits;
        let Some(brake) = self.watchdog.brake.as_mut() else {
            return out;
        };
        brake.velocity = slow_down(brake.velocity, max_acceleration, dt);
        brake.angular = slow_down(brake.angular, max_angular_acceleration, dt);
        brake.ticks = brake.ticks.saturating_add(1);
        let step = brake.velocity * dt;
        brake.travelled += step.norm();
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
        out.setpoint = Some(brake.setpoint);
        self.last = Some(brake.setpoint);
        if brake.velocity.norm() == 0.0 && brake.angular.norm() == 0.0 {
            let (ticks, travelled, silent) = (brake.ticks, brake.travelled, brake.silent);
            self.watchdog.brake = None;
            self.reason = Some(StopReason::Watchdog {
                silent_ms: millis(silent),
                braking_ms: millis(Duration::from_micros(
                    u64::from(ticks).saturating_mul(1_000_000)
                        / u64::from(self.config.control_rate_hz.max(1)),
                )),
                braking_mm: (travelled * 1000.0) as u32,
            });
            let _ = out.events.push(Event::Finished(self.status()));
        }
        out
    }
}
