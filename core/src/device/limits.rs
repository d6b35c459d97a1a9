//! Device-side limits: a workspace and gripper check of the whole path before motion
//! (and before a scene update takes effect) and a per-tick monitor. Speed and
//! acceleration are kept by the time scaler ([`crate::TimeScaler`]); the monitor is
//! the safety net behind it. Violations are reported, never clamped.
//!
//! The monitor's speed is the finite difference of consecutive setpoints, its
//! acceleration the difference of two velocities averaged over a window of about one
//! demonstrated sample period, its jerk (linear and angular) the third difference of
//! consecutive setpoints: what an arm's controller computes from consecutive commands
//! (the jerk filter behind the scaler bounds exactly that, [`crate::method::smooth`]).

use heapless::Deque;

use embedded_storage::nor_flash::NorFlash;

use super::Controller;
use crate::link::wire::{AdaptFault, LimitViolation, Limits, Refusal};
use crate::math;
use crate::method::adapt::Adaptation;
use crate::method::reproduce::Setpoint;
use crate::{Error, Program};

/// Relative slack of the per-tick speed check over the pre-check (f32 rounding of
/// the tick times).
pub const TICK_SPEED_SLACK: f32 = 0.01;
/// Relative slack of the per-tick acceleration check.
pub const TICK_ACCELERATION_SLACK: f32 = 0.05;
/// Relative slack of the per-tick jerk check (the filter plans within
/// [`crate::method::smooth::JERK_PLAN`] of the limit; the rest is the setpoints'
/// rounding).
pub const TICK_JERK_SLACK: f32 = 0.05;
/// The `f32` rounding of a setpoint coordinate of at most `|x|` (one unit in its last
/// place, an upper bound): the finite differences of rounded setpoints carry it, so
/// the monitor allows a difference of `k` setpoints `k` of them over its limit (`2`
/// for a speed, `4` for an acceleration, `8` for a jerk, over the period's power), or
/// a low limit (a jerk of 100 m/s^3 at 1 kHz near 1 m: 950 m/s^3 of rounding) would
/// stop every motion at its first ticks for the monitor's own rounding.
fn rounding(points: &[[f32; 3]]) -> f32 {
    let largest = points
        .iter()
        .flatten()
        .fold(0.0f32, |m, &x| m.max(libm::fabsf(x)));
    largest * f32::EPSILON
}

/// The rounding of a unit quaternion's components, as [`rounding`] of a coordinate.
const QUATERNION_ROUNDING: f32 = f32::EPSILON;

/// Longest acceleration window of the tick monitor, ticks.
pub const MAX_WINDOW: usize = 64;

fn norm(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    math::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
}

/// `|a - 2 b + c|`.
fn second_difference(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> f32 {
    let d = [
        a[0] - 2.0 * b[0] + c[0],
        a[1] - 2.0 * b[1] + c[1],
        a[2] - 2.0 * b[2] + c[2],
    ];
    math::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
}

fn sub_scaled(a: [f32; 3], b: [f32; 3], k: f32) -> [f32; 3] {
    [(a[0] - b[0]) * k, (a[1] - b[1]) * k, (a[2] - b[2]) * k]
}

/// Box and gripper of one setpoint.
pub fn check_point(sp: &Setpoint, limits: &Limits) -> Result<(), LimitViolation> {
    for (axis, ((&v, &lo), &hi)) in sp
        .pose
        .position
        .iter()
        .zip(limits.workspace_min.iter())
        .zip(limits.workspace_max.iter())
        .enumerate()
    {
        if !(v >= lo && v <= hi) {
            return Err(LimitViolation::Workspace {
                t: sp.t,
                axis: axis as u8,
                value: v,
                min: lo,
                max: hi,
            });
        }
    }
    let g = sp.gripper;
    if !(g >= limits.gripper_min && g <= limits.gripper_max) {
        return Err(LimitViolation::Gripper {
            t: sp.t,
            value: g,
            min: limits.gripper_min,
            max: limits.gripper_max,
        });
    }
    Ok(())
}

/// Checks the reproduced samples at and after `from_t` (and the one before it):
/// box and gripper (the path between samples stays in the box, which is convex;
/// speed and acceleration are the time scaler's, [`crate::TimeScaler`]). O(n).
pub fn check_trajectory<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
    adaptation: &Adaptation<M, S>,
    limits: &Limits,
    from_t: f32,
) -> Result<Result<(), LimitViolation>, Error> {
    let samples = program.samples();
    let first = samples
        .iter()
        .position(|s| s.sample.t >= from_t)
        .unwrap_or(samples.len())
        .saturating_sub(1);
    for j in first..samples.len() {
        if let Err(v) = check_point(&adaptation.sample(program, j)?, limits) {
            return Ok(Err(v));
        }
    }
    Ok(Ok(()))
}

/// The per-tick monitor of a running motion.
#[derive(Clone, Debug)]
pub struct TickMonitor {
    window: usize,
    dt: f32,
    /// The latest positions: `2 window + 1`, at least 4 (the jerk's).
    history: Deque<[f32; 3], { 2 * MAX_WINDOW + 2 }>,
    /// The orientation of the last setpoint (for the angular speed).
    turned_from: Option<crate::Pose>,
    /// The latest angular velocities, newest last (for the angular jerk).
    turns: Deque<[f32; 3], 3>,
}

impl TickMonitor {
    /// A monitor for ticks `dt` seconds apart with an acceleration window of
    /// `window` ticks (clamped to `1..=MAX_WINDOW`).
    pub fn new(dt: f32, window: usize) -> Self {
        TickMonitor {
            window: window.clamp(1, MAX_WINDOW),
            dt,
            history: Deque::new(),
            turned_from: None,
            turns: Deque::new(),
        }
    }

    /// The window (ticks) for a program sampled every `period` seconds at `rate_hz`.
    pub fn window_for(period: f32, rate_hz: f32) -> usize {
        let w = libm::roundf(period * rate_hz);
        if w.is_finite() && w >= 1.0 {
            (w as usize).min(MAX_WINDOW)
        } else {
            1
        }
    }

    /// Forgets the history (a new motion).
    pub fn reset(&mut self) {
        self.history.clear();
        self.turned_from = None;
        self.turns.clear();
    }

    /// Checks one tick's setpoint and remembers it.
    pub fn check(&mut self, sp: &Setpoint, limits: &Limits) -> Result<(), LimitViolation> {
        check_point(sp, limits)?;
        if let (Some(prev), Ok(q1)) = (self.turned_from, sp.pose.try_rotation()) {
            if let Ok(q0) = prev.try_rotation() {
                let w = crate::method::pose::rotation_between(&q0, &q1) / self.dt;
                let rate = w.norm();
                // An angle from two rounded quaternions: about 2 roundings each.
                let turn_rounding = 4.0 * QUATERNION_ROUNDING;
                let allowed =
                    limits.max_angular_speed * (1.0 + TICK_SPEED_SLACK) + turn_rounding / self.dt;
                if !(rate <= allowed) {
                    return Err(LimitViolation::AngularSpeed {
                        t: sp.t,
                        value: rate,
                        limit: limits.max_angular_speed,
                    });
                }
                if self.turns.is_full() {
                    let _ = self.turns.pop_front();
                }
                let _ = self.turns.push_back([w.x, w.y, w.z]);
                if let (Some(&a), Some(&b), Some(&c)) = (
                    self.turns.front(),
                    self.turns.iter().nth(1),
                    self.turns.back(),
                ) {
                    let jerk = second_difference(a, b, c) / (self.dt * self.dt);
                    let dt3 = self.dt * self.dt * self.dt;
                    let allowed = limits.max_angular_jerk * (1.0 + TICK_JERK_SLACK)
                        + 4.0 * turn_rounding / dt3;
                    if !(jerk <= allowed) {
                        return Err(LimitViolation::AngularJerk {
                            t: sp.t,
                            value: jerk,
                            limit: limits.max_angular_jerk,
                        });
                    }
                }
            }
        }
        self.turned_from = Some(sp.pose);
        let p = sp.pose.position;
        if let Some(&prev) = self.history.back() {
            let speed = norm(p, prev) / self.dt;
            let allowed =
                limits.max_speed * (1.0 + TICK_SPEED_SLACK) + 2.0 * rounding(&[p, prev]) / self.dt;
            if !(speed <= allowed) {
                return Err(LimitViolation::Speed {
                    t: sp.t,
                    value: speed,
                    limit: limits.max_speed,
                });
            }
        }
        let kept = (2 * self.window + 1).max(4);
        if self.history.len() >= kept {
            let _ = self.history.pop_front();
        }
        // Capacity is 2 MAX_WINDOW + 2 >= kept after the pop.
        let _ = self.history.push_back(p);
        let newest = |k: usize| self.history.iter().rev().nth(k).copied();
        if let (Some(p0), Some(p1), Some(p2), Some(p3)) =
            (newest(0), newest(1), newest(2), newest(3))
        {
            let third = [
                p0[0] - 3.0 * p1[0] + 3.0 * p2[0] - p3[0],
                p0[1] - 3.0 * p1[1] + 3.0 * p2[1] - p3[1],
                p0[2] - 3.0 * p1[2] + 3.0 * p2[2] - p3[2],
            ];
            let dt3 = self.dt * self.dt * self.dt;
            let jerk = norm(third, [0.0; 3]) / dt3;
            let allowed =
                limits.max_jerk * (1.0 + TICK_JERK_SLACK) + 8.0 * rounding(&[p0, p1, p2, p3]) / dt3;
            if !(jerk <= allowed) {
                return Err(LimitViolation::Jerk {
                    t: sp.t,
                    value: jerk,
                    limit: limits.max_jerk,
                });
            }
        }
        if self.history.len() > 2 * self.window {
            let span = self.window as f32 * self.dt;
            let (Some(a), Some(b), Some(c)) =
                (newest(2 * self.window), newest(self.window), newest(0))
            else {
                return Ok(());
            };
            let v0 = sub_scaled(b, a, 1.0 / span);
            let v1 = sub_scaled(c, b, 1.0 / span);
            let acc = norm(v1, v0) / span;
            let allowed = limits.max_acceleration * (1.0 + TICK_ACCELERATION_SLACK)
                + 4.0 * rounding(&[a, b, c]) / (span * span);
            if !(acc <= allowed) {
                return Err(LimitViolation::Acceleration {
                    t: sp.t,
                    value: acc,
                    limit: limits.max_acceleration,
                });
            }
        }
        Ok(())
    }
}
impl<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
    Controller<F, B, N, M, S>
{
    /// Refuses an adaptation whose trajectory from `from_t` on breaks the limits.
    pub(super) fn check_limits(
        &self,
        adaptation: &Adaptation<M, S>,
        from_t: f32,
    ) -> Result<(), Refusal> {
        match check_trajectory(&self.program, adaptation, &self.limits, from_t) {
            Ok(Ok(())) => Ok(()),
            Ok(Err(violation)) => Err(Refusal::Limit { violation }),
            Err(e) => Err(Refusal::Adapt {
                fault: AdaptFault::from_error(e),
            }),
        }
    }
}
