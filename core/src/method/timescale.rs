//! Time scaling of an adapted path within velocity and acceleration limits, as a
//! stream with a fixed look-ahead, the same code on the device and on the host.
//!
//! The adapted path is the reproduced samples (knots) joined as the stream joins
//! them ([`Adaptation::setpoint_at`]: positions linearly, orientations by slerp), so
//! between knots `i` and `i + 1` the path velocity `dp/dtau = v_i` and the angular
//! velocity `w_i` are constant. The scaler picks, tick by tick at the control period
//! `h`, the path-time step `delta_k = tau_(k+1) - tau_k` in `(0, h]` (`dtau/dt =
//! delta / h <= 1`): the path, and the gripper's place along it, are kept; only
//! time is slowed. What it bounds is what a tick monitor measures: the finite
//! differences of consecutive setpoints, `u_k = (p_(k+1) - p_k) / h` and
//! `(u_k - u_(k-1)) / h`, linear and angular, with the arm at rest before the first
//! and after the last setpoint.
//!
//! Rules, for `delta_(k-1)` and the knots around `tau_k` (`r = h (1 + 2^-8)`):
//! - *Frozen* ticks, with a knot within `r` of `tau_k`, keep `delta_k = delta_(k-1)`.
//!   Their window `[tau_(k-1), tau_(k+1)]` then only crosses knots (each velocity
//!   jump counts once, `|(u_k - u_(k-1)) / h| <= delta * (sum of jumps) / h^2`), so a
//!   junction cap bounds it; every knot's *zone cap* is the least of its junction
//!   cap (jumps of the knots within `2r` after it) and the speed caps of the
//!   segments its frozen ticks step over.
//! - *Free* ticks lie inside one segment: `|(u_k - u_(k-1)) / h| = |v_i| |delta_k -
//!   delta_(k-1)| / h^2`, so `delta` may change by `rho_i = h^2 A / |v_i|` (and the
//!   angular counterpart) per tick, up to the segment's speed cap, and no more than
//!   lets it brake (by `rho_i` a tick) to the next zone's cap before that zone.
//! - A backward pass over the look-ahead window gives each knot the largest step
//!   with which its zone can be entered and everything after it kept, down to a
//!   full stop at the window's last knot: the scaler can always stop within the
//!   `K` samples it holds, and what it chose stays feasible as the window moves on
//!   (a later sample only relaxes that stop).
//!
//! Guarantee (exact arithmetic on the `f32` path): every finite difference within
//! its limit; angular ones to first order in the rotation per tick (a tick that
//! crosses a knot composes two rotations). Measured in `f32`, add the rounding of
//! the setpoints (a few ulp of the coordinates, over `h^2`) and, while unscaled, of
//! the `f32` grid times the unscaled stream uses. While the unscaled stream fits
//! (every step `h` allowed), the output *is* the unscaled stream, bit for bit,
//! `tau = t` (the same calls as [`Adaptation::resample_into`]); from the first
//! slow-down on it runs in path coordinates (segment, offset), and where it runs at
//! full speed again it is the unscaled motion delayed.
//!
//! Cost: O(1) per tick; each sample, when it enters the window, costs one
//! [`Adaptation::sample`] on one tick and a backward pass over the window, O(K)
//! (times the knots within `2h` of each other), on the next: no tick does both. A window shorter than the path's braking
//! distance slows the motion; one too short to reach a knot past the next one's
//! zone is refused ([`TimeScaleError::WindowTooShort`]).

use heapless::Deque;

use crate::math;
use crate::method::adapt::Adaptation;
use crate::method::pose::{interpolate, rotation_between};
use crate::method::program::Program;
use crate::method::reproduce::{grid_time, Cursor, Setpoint};
use crate::method::smooth::{JerkFilter, FILTER_RANGE, SMOOTHING_CAPACITY};
use crate::Error;

/// Limits of the tool's motion: m/s, m/s², m/s³, rad/s, rad/s², rad/s³.
/// `f32::INFINITY` is no limit. Speed and acceleration are the scaler's; the jerk is
/// kept by the box filter behind it ([`crate::method::smooth`]).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TimeLimits {
    /// Linear speed of the tool centre, m/s.
    pub max_speed: f32,
    /// Linear acceleration, m/s².
    pub max_acceleration: f32,
    /// Angular speed, rad/s.
    pub max_angular_speed: f32,
    /// Angular acceleration, rad/s².
    pub max_angular_acceleration: f32,
    /// Linear jerk, m/s³.
    pub max_jerk: f32,
    /// Angular jerk, rad/s³.
    pub max_angular_jerk: f32,
    /// With a jerk limit, the path's corners (the samples) are blended over this
    /// time, s (a moving average of about this many control periods before the jerk
    /// filter, [`crate::method::smooth`]); 0: none.
    /// [`TimeLimits::from_demonstration`] sets the program's mean sample period,
    /// so that a corner's velocity change spreads over the time the demonstration
    /// took for it; [`TimeLimits::capped_by`] keeps this one's.
    pub blend_time: f32,
}

/// Which limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Limit {
    /// [`TimeLimits::max_speed`].
    Speed,
    /// [`TimeLimits::max_acceleration`].
    Acceleration,
    /// [`TimeLimits::max_angular_speed`].
    AngularSpeed,
    /// [`TimeLimits::max_angular_acceleration`].
    AngularAcceleration,
    /// [`TimeLimits::max_jerk`].
    Jerk,
    /// [`TimeLimits::max_angular_jerk`].
    AngularJerk,
    /// [`TimeLimits::blend_time`] (must be finite and not negative).
    BlendTime,
}

/// Why time scaling failed.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TimeScaleError {
    /// A limit is not positive (or NaN).
    BadLimit {
        /// Which.
        limit: Limit,
        /// Its value.
        value: f32,
    },
    /// The control rate is not finite and positive, or the path too long for it.
    BadRate,
    /// The look-ahead window of `capacity` samples holds too little path to pass
    /// sample `sample` (fewer than about `4 h` of path time beyond the next knot).
    WindowTooShort {
        /// `K`.
        capacity: usize,
        /// The sample that could not be passed.
        sample: usize,
    },
    /// After a change of the path ([`TimeScaler::reload`]): from its current speed
    /// the motion cannot slow down in time for sample `sample` within the limits.
    CannotSlowInTime {
        /// The first sample whose zone it would enter too fast.
        sample: usize,
    },
    /// Reading the adapted path failed.
    Path(Error),
    /// Sample `sample` of the adapted path lies farther from the world origin than
    /// the jerk filter averages ([`crate::method::smooth::FILTER_RANGE`] m; or its
    /// gripper width is beyond that).
    OutOfRange {
        /// The sample.
        sample: usize,
    },
}

impl core::fmt::Display for TimeScaleError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            TimeScaleError::BadLimit { limit, value } => {
                write!(f, "the {limit:?} limit {value} is not positive")
            }
            TimeScaleError::BadRate => write!(f, "the control rate is not a positive number of Hz"),
            TimeScaleError::WindowTooShort { capacity, sample } => write!(
                f,
                "the look-ahead of {capacity} samples cannot pass sample {sample}: samples closer than about three control periods"
            ),
            TimeScaleError::CannotSlowInTime { sample } => write!(
                f,
                "the motion cannot slow down in time for sample {sample} within the limits"
            ),
            TimeScaleError::Path(e) => write!(f, "{e}"),
            TimeScaleError::OutOfRange { sample } => write!(
                f,
                "sample {sample} is more than {FILTER_RANGE} m from the world origin (or its gripper width more than that): beyond what the jerk filter averages"
            ),
        }
    }
}

impl From<Error> for TimeScaleError {
    fn from(e: Error) -> Self {
        TimeScaleError::Path(e)
    }
}

/// The look-ahead window, in samples, of the host's and the device's scalers
/// (`TimeScaler<LOOKAHEAD>`): the same window on both, so that they compute the same
/// stream.
pub const LOOKAHEAD: usize = 32;

/// Half-width of a knot's frozen zone, in control periods (a little over one, so
/// that the `f32` rounding of times cannot hide a knot from a tick's window).
const REACH: f32 = 1.0 + 1.0 / 256.0;
/// Share of the braking rate the backward pass plans with (slack for rounding).
const PLAN: f32 = 1.0 - 1.0 / 256.0;
/// How far a step may exceed its plan by `f32` rounding (the plan's own comparisons
/// are made in different orders) before [`TimeScaler::reload`] calls it too fast.
const ROUNDING: f32 = 1.0 + 1.0 / 1024.0;
/// Headroom of [`TimeLimits::from_demonstration`] over the measured peaks, so that
/// the demonstration's own timing fits after `f32` rounding.
const HEADROOM: f32 = 1.0 + 1.0 / 1024.0;

impl TimeLimits {
    /// No limit at all.
    pub const UNLIMITED: TimeLimits = TimeLimits {
        max_speed: f32::INFINITY,
        max_acceleration: f32::INFINITY,
        max_angular_speed: f32::INFINITY,
        max_angular_acceleration: f32::INFINITY,
        max_jerk: f32::INFINITY,
        max_angular_jerk: f32::INFINITY,
        blend_time: 0.0,
    };

    /// Each limit the lesser of the two: how the device's limits, and `adapt`'s
    /// options, cap the demonstration's own peaks (one rule, so that the host and the
    /// device scale alike).
    pub fn capped_by(&self, cap: &TimeLimits) -> TimeLimits {
        TimeLimits {
            max_speed: self.max_speed.min(cap.max_speed),
            max_acceleration: self.max_acceleration.min(cap.max_acceleration),
            max_angular_speed: self.max_angular_speed.min(cap.max_angular_speed),
            max_angular_acceleration: self
                .max_angular_acceleration
                .min(cap.max_angular_acceleration),
            max_jerk: self.max_jerk.min(cap.max_jerk),
            max_angular_jerk: self.max_angular_jerk.min(cap.max_angular_jerk),
            blend_time: self.blend_time,
        }
    }

    /// The filters behind the scaler at the control period `h` and the limits the
    /// scaler plans within (the same rule on the host and the device): none
    /// (`(1, 1)`) and these limits without a jerk limit or where the scaler's own
    /// acceleration switches (`2 A / h`) stay within it. Else the corner blend
    /// over `blend_time` (at least 1 period), and the jerk filter's width
    /// ([`JerkFilter::width_for`]), with the accelerations lowered where its widest
    /// window could not keep the jerk within its limit otherwise.
    pub fn planned(&self, h: f32) -> (usize, usize, TimeLimits) {
        let width = |a: f32, j: f32| JerkFilter::width_for(a, j, h).unwrap_or(SMOOTHING_CAPACITY);
        let n = width(self.max_acceleration, self.max_jerk)
            .max(width(self.max_angular_acceleration, self.max_angular_jerk));
        if n == 1 {
            // No jerk limit, or the scaler's own switches stay within it.
            return (1, 1, *self);
        }
        let periods = libm::roundf(self.blend_time / h);
        let blend = if periods >= SMOOTHING_CAPACITY as f32 {
            SMOOTHING_CAPACITY
        } else if periods > 1.0 {
            periods as usize
        } else {
            1
        };
        let planned = |a: f32, j: f32| a.min(JerkFilter::acceleration_for(n, j, h));
        (
            blend,
            n,
            TimeLimits {
                max_acceleration: planned(self.max_acceleration, self.max_jerk),
                max_angular_acceleration: planned(
                    self.max_angular_acceleration,
                    self.max_angular_jerk,
                ),
                ..*self
            },
        )
    }

    /// Refuses a limit that is not positive (NaN included).
    pub fn check(&self) -> Result<(), TimeScaleError> {
        let all = [
            (Limit::Speed, self.max_speed),
            (Limit::Acceleration, self.max_acceleration),
            (Limit::AngularSpeed, self.max_angular_speed),
            (Limit::AngularAcceleration, self.max_angular_acceleration),
            (Limit::Jerk, self.max_jerk),
            (Limit::AngularJerk, self.max_angular_jerk),
        ];
        match all.iter().find(|(_, value)| !(*value > 0.0)) {
            Some(&(limit, value)) => Err(TimeScaleError::BadLimit { limit, value }),
            None if !(self.blend_time >= 0.0 && self.blend_time.is_finite()) => {
                Err(TimeScaleError::BadLimit {
                    limit: Limit::BlendTime,
                    value: self.blend_time,
                })
            }
            None => Ok(()),
        }
    }

    /// The demonstration's own peaks as the scaler measures motion at `rate_hz`:
    /// the largest segment speed (linear, angular) and the largest junction
    /// acceleration (velocity jumps within `2h` of a knot over `h`, from rest at the
    /// start and to rest at the end), plus 0.1 % for rounding. With these limits the
    /// demonstration played in its own scene is not slowed (given a window longer
    /// than its braking distance), and a farther target takes longer. A peak of 0
    /// (no rotation in the demonstration, say) gives no limit. O(n).
    pub fn from_demonstration<const N: usize, const M: usize, const S: usize>(
        program: &Program<N, M, S>,
        rate_hz: f32,
    ) -> Result<TimeLimits, TimeScaleError> {
        let h = period(rate_hz)?;
        let samples = program.samples();
        let at = |j: usize| {
            samples.get(j).map(|s| Setpoint {
                t: s.sample.t,
                pose: s.sample.pose,
                gripper: s.sample.gripper,
                segment: s.segment,
            })
        };
        let velocity = |j: usize| match (at(j), at(j.saturating_add(1))) {
            (Some(a), Some(b)) => segment_velocity(&a, &b, j),
            _ => Ok(Velocity::REST),
        };
        let mut peak = [0.0f32; 4];
        for j in 0..samples.len() {
            let v = velocity(j)?;
            peak[0] = peak[0].max(norm(v.linear));
            peak[1] = peak[1].max(norm(v.angular));
        }
        // Every velocity is valid now (checked above).
        let jump_at = |j: usize| {
            let incoming = match j.checked_sub(1) {
                Some(i) => velocity(i).ok()?,
                None => Velocity::REST,
            };
            Some((at(j)?.t, Jump::between(&incoming, &velocity(j).ok()?)))
        };
        for (j, s) in samples.iter().enumerate() {
            let sum = junction_sum((j..samples.len()).map_while(jump_at), s.sample.t, h);
            peak[2] = peak[2].max(sum.linear / h);
            peak[3] = peak[3].max(sum.angular / h);
        }
        let limit = |p: f32| {
            if p > 0.0 {
                p * HEADROOM
            } else {
                f32::INFINITY
            }
        };
        let limits = TimeLimits {
            max_speed: limit(peak[0]),
            max_angular_speed: limit(peak[1]),
            max_acceleration: limit(peak[2]),
            max_angular_acceleration: limit(peak[3]),
            max_jerk: f32::INFINITY,
            max_angular_jerk: f32::INFINITY,
            blend_time: match (samples.first(), samples.last()) {
                (Some(a), Some(b)) if samples.len() > 1 => {
                    (b.sample.t - a.sample.t) / (samples.len() - 1) as f32
                }
                _ => 0.0,
            },
        };
        limits.check()?;
        Ok(limits)
    }

    /// A lower bound on how long `adaptation` of `program` takes within these limits,
    /// seconds, without streaming it: the adapted path's length `L` and total turn
    /// `Θ` at the top speeds (`L / v`, `Θ / ω`), or from rest to rest at the top
    /// accelerations (`2 sqrt(L / a)`, `2 sqrt(Θ / α)`), whichever is longest. O(n).
    pub fn least_duration<const N: usize, const M: usize, const S: usize>(
        &self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<f32, TimeScaleError> {
        let (mut length, mut turn) = (0.0f32, 0.0f32);
        let mut previous: Option<Setpoint> = None;
        for j in 0..program.samples().len() {
            let here = adaptation.sample(program, j)?;
            if let Some(a) = previous {
                let v = segment_velocity(&a, &here, j.saturating_sub(1))?;
                let dt = here.t - a.t;
                length += norm(v.linear) * dt;
                turn += norm(v.angular) * dt;
            }
            previous = Some(here);
        }
        let at_speed = |x: f32, v: f32| if v.is_finite() { x / v } else { 0.0 };
        let from_rest = |x: f32, a: f32| {
            if a.is_finite() {
                2.0 * libm::sqrtf(x / a)
            } else {
                0.0
            }
        };
        Ok(at_speed(length, self.max_speed)
            .max(at_speed(turn, self.max_angular_speed))
            .max(from_rest(length, self.max_acceleration))
            .max(from_rest(turn, self.max_angular_acceleration)))
    }
}

fn period(rate_hz: f32) -> Result<f32, TimeScaleError> {
    if rate_hz.is_finite() && rate_hz > 0.0 && (1.0 / rate_hz).is_normal() {
        Ok(1.0 / rate_hz)
    } else {
        Err(TimeScaleError::BadRate)
    }
}

fn norm(v: [f32; 3]) -> f32 {
    math::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
}

fn difference(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `limit / value`, infinite for a zero value.
fn ratio(limit: f32, value: f32) -> f32 {
    if value > 0.0 {
        limit / value
    } else {
        f32::INFINITY
    }
}

/// Path velocity of a segment, per second of path time.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Velocity {
    linear: [f32; 3],
    angular: [f32; 3],
}

impl Velocity {
    const REST: Velocity = Velocity {
        linear: [0.0; 3],
        angular: [0.0; 3],
    };
}

/// The velocity from knot `a` (sample `j`) to knot `b`, as the stream interpolates.
fn segment_velocity(a: &Setpoint, b: &Setpoint, j: usize) -> Result<Velocity, TimeScaleError> {
    let corrupt = TimeScaleError::Path(Error::CorruptProgram { at: j });
    let dt = b.t - a.t;
    if !(dt > 0.0) {
        return Err(corrupt);
    }
    let (Ok(qa), Ok(qb)) = (a.pose.try_rotation(), b.pose.try_rotation()) else {
        return Err(corrupt);
    };
    let w = rotation_between(&qa, &qb) / dt;
    let d = difference(b.pose.position, a.pose.position);
    Ok(Velocity {
        linear: [d[0] / dt, d[1] / dt, d[2] / dt],
        angular: [w.x, w.y, w.z],
    })
}

/// Size of a knot's velocity jump, linear and angular.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Jump {
    linear: f32,
    angular: f32,
}

impl Jump {
    fn between(incoming: &Velocity, outgoing: &Velocity) -> Jump {
        Jump {
            linear: norm(difference(outgoing.linear, incoming.linear)),
            angular: norm(difference(outgoing.angular, incoming.angular)),
        }
    }
}

/// Sum of the jumps of the knots at `t ..= t + 2 r` (`knots` in time order,
/// starting at or after `t`): all that a frozen tick's window can cross.
fn junction_sum(knots: impl Iterator<Item = (f32, Jump)>, t: f32, h: f32) -> Jump {
    knots
        .take_while(|(ts, _)| *ts - t <= 2.0 * REACH * h)
        .fold(Jump::default(), |sum, (_, j)| Jump {
            linear: sum.linear + j.linear,
            angular: sum.angular + j.angular,
        })
}

/// One reproduced sample in the look-ahead window.
#[derive(Clone, Copy, Debug)]
struct Knot {
    point: Setpoint,
    /// Velocity of the segment into it (rest before the first).
    incoming: Velocity,
    /// The segment out of it (rest after the last); `None` until the next sample
    /// is in the window.
    outgoing: Option<Leg>,
    /// Its zone cap, once the window reaches `2r` past it (it does not change then).
    zone: Option<f32>,
    /// Largest step with which its zone may be entered; 0 when not yet known.
    entry_step: f32,
}

/// A segment between two knots: its velocity and, computed once when it enters
/// the window, its speed cap and braking rate ([`TimeScaler::segment_caps`]).
#[derive(Clone, Copy, Debug)]
struct Leg {
    velocity: Velocity,
    /// Largest step, seconds of path time per tick.
    cap: f32,
    /// Largest change of the step per tick.
    rate: f32,
}

/// How the current tick's path time is held.
#[derive(Clone, Copy, Debug)]
enum Clock {
    /// Not slowed yet: `tau = t` on the unscaled grid.
    Grid(Cursor),
    /// Path coordinates: `offset` seconds past the window's first knot.
    Path { offset: f32 },
}

/// How a tick relates to the unscaled stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ScaleStatus {
    /// The unscaled stream's setpoint, bit for bit (`tau = t`).
    Unscaled,
    /// Slowed (now or before: the path runs behind the demonstrated clock).
    Slowed,
    /// The last setpoint: the path's end. Further calls repeat it.
    Finished,
}

/// One tick's output.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ScaledTick {
    /// The setpoint; its `t` is wall time (`t_0 + k / rate`; the grid time while
    /// unscaled).
    pub setpoint: Setpoint,
    /// Path time `tau` (the demonstrated clock) the setpoint is taken at.
    pub path_time: f32,
    /// See [`ScaleStatus`].
    pub status: ScaleStatus,
}

/// The streaming time scaler: feed it the adapted path, one call per control tick.
/// `K` is the look-ahead window in samples (it can always stop within them).
///
/// ```
/// use teachonce_core::{adapt, learn, AdaptConfig, DemoSample, LearnConfig, Pose, Program};
/// use teachonce_core::{ScaleStatus, TimeLimits, TimeScaler};
/// let down = [0.0, 1.0, 0.0, 0.0];
/// // 0.2 m in 0.98 s, 0.2 m/s.
/// let demo: Vec<DemoSample> = (0..50)
///     .map(|j| DemoSample {
///         t: j as f32 * 0.02,
///         pose: Pose { position: [0.3 + 0.004 * j as f32, 0.0, 0.3], orientation: down },
///         gripper: 0.05,
///     })
///     .collect();
/// let mut program: Box<Program<64, 2, 4>> = Box::default();
/// learn(&demo, &[], &LearnConfig::default(), &mut program).unwrap();
/// let start = program.frames()[0].pose; // demo[0] on the compact encoding's grid
/// let adapted = adapt(&program, &start, &[], &AdaptConfig::default()).unwrap();
/// // Half the speed: twice as long (and 0.1 s to start from and come to rest at
/// // 5 m/s^2), the same path to its end.
/// let limits = TimeLimits { max_speed: 0.1, max_acceleration: 5.0, ..TimeLimits::UNLIMITED };
/// let mut scaler = TimeScaler::<16>::new(&limits, 1000.0).unwrap();
/// let last = loop {
///     let tick = scaler.next(adapted.program(), adapted.adaptation()).unwrap();
///     assert!(tick.path_time <= tick.setpoint.t);
///     if tick.status == ScaleStatus::Finished {
///         break tick;
///     }
/// };
/// let end = program.samples()[49].sample; // demo[49] on the compact encoding's grid
/// assert_eq!(last.path_time, end.t);
/// assert_eq!(last.setpoint.pose, end.pose);
/// assert!(last.setpoint.t > 1.96 && last.setpoint.t < 2.1, "{}", last.setpoint.t);
/// ```
#[derive(Clone, Debug)]
pub struct TimeScaler<const K: usize> {
    limits: TimeLimits,
    rate_hz: f32,
    h: f32,
    /// Index of the next tick.
    tick: usize,
    /// The window: samples `first..first + knots.len()`.
    knots: Deque<Knot, K>,
    first: usize,
    clock: Clock,
    /// The last step, `delta_(k-1)`.
    step: f32,
    /// Path time of the next tick.
    tau: f32,
    finished: Option<ScaledTick>,
    /// The samples streamed: `begin..end` (`end` clipped to the program's length).
    begin: usize,
    end: usize,
    /// Streaming a part of the path ([`TimeScaler::over`]): in path coordinates
    /// from its first tick.
    ranged: bool,
    /// Pausing or paused ([`TimeScaler::pause`]): the stream's own end, which
    /// [`TimeScaler::resume`] restores.
    paused_end: Option<usize>,
    /// Resumed while slowing at a speed the path ahead does not admit: it comes to
    /// rest first, then goes on at once.
    resume_at_rest: bool,
    /// A sample entered the window on the tick before: its backward pass is this
    /// tick's window work ([`TimeScaler::maintain`]).
    pass_pending: bool,
    /// The corner blend and jerk filter behind the scaler ([`crate::method::smooth`]).
    filter: JerkFilter,
    /// The corner blend's window, ticks (1: none).
    blend: usize,
    /// The filtered stream's own clock: its last tick's time, whether the
    /// unfiltered stream is at rest while the filter still moves (each such tick one
    /// period after the last), the shift of the unfiltered stream's times since,
    /// and the filtered stream's rest once reached.
    filtered: FilterClock,
}

/// See [`TimeScaler::filtered`].
#[derive(Clone, Copy, Debug, Default)]
struct FilterClock {
    last_t: f32,
    draining: bool,
    offset: f32,
    rest: Option<ScaledTick>,
}

impl<const K: usize> TimeScaler<K> {
    /// A scaler for ticks at `rate_hz` within `limits`: speed and acceleration
    /// planned by the scaler, the jerk kept by its filter (with the accelerations
    /// lowered where the filter alone could not: [`TimeLimits::planned`]).
    pub fn new(limits: &TimeLimits, rate_hz: f32) -> Result<Self, TimeScaleError> {
        limits.check()?;
        let h = period(rate_hz)?;
        let (blend, width, planned) = limits.planned(h);
        Ok(TimeScaler {
            limits: planned,
            rate_hz,
            h,
            tick: 0,
            knots: Deque::new(),
            first: 0,
            clock: Clock::Grid(Cursor::default()),
            step: h,
            tau: 0.0,
            finished: None,
            begin: 0,
            end: usize::MAX,
            ranged: false,
            paused_end: None,
            resume_at_rest: false,
            pass_pending: false,
            filter: JerkFilter::new(blend, width),
            blend,
            filtered: FilterClock::default(),
        })
    }

    /// The limits the scaler plans within ([`TimeLimits::planned`]).
    pub fn limits(&self) -> &TimeLimits {
        &self.limits
    }

    /// The jerk filter behind the scaler: its width, and the unfiltered setpoints it
    /// holds (a braking motion goes on from their velocity).
    pub fn filter(&self) -> &JerkFilter {
        &self.filter
    }

    /// Starts over on samples `first..=last` only, from rest at `first` to rest at
    /// `last` (a segment run by the executive, [`crate::behavior::Conductor`]). The
    /// ticks run in path coordinates from the start (never the unscaled grid).
    pub fn over(&mut self, first: usize, last: usize) {
        self.begin = first;
        self.end = last.saturating_add(1);
        self.ranged = true;
        self.reset();
    }

    /// The program sample at or before the path time of the next tick.
    pub fn sample(&self) -> usize {
        self.first
    }

    /// Whether the stream's end is in the look-ahead window: from here on the plan
    /// slows for it, so this is when [`TimeScaler::extend`] must be decided for the
    /// motion to go on through it as if it were not there.
    pub fn end_in_view(&self) -> bool {
        self.first.saturating_add(K) >= self.end
    }

    /// Moves the end of a running stream started with [`TimeScaler::over`] on to
    /// sample `last` (a behavior going on into its next segment without coming to
    /// rest, [`crate::behavior::Conductor`]) and re-reads the window from
    /// `adaptation` keeping the place on the path and the current speed (as
    /// [`TimeScaler::reload`]). `Ok(false)`, nothing changed, when the stream is not
    /// running (not started, at its end, or pausing); refused with
    /// [`TimeScaleError::CannotSlowInTime`], the scaler as before, when the path ahead
    /// cannot be kept within the limits from the current speed. O(K).
    pub fn extend<const N: usize, const M: usize, const S: usize>(
        &mut self,
        last: usize,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<bool, TimeScaleError> {
        if !self.ranged || self.tick == 0 || self.finished.is_some() || self.paused_end.is_some() {
            return Ok(false);
        }
        let end = self.end;
        self.end = last.saturating_add(1).max(end);
        match self.reload(program, adaptation) {
            Ok(()) => Ok(true),
            Err(e) => {
                self.end = end;
                Err(e)
            }
        }
    }

    /// Ends the stream early, at the nearest sample of the look-ahead window at which
    /// the motion can come to rest within the limits from its current step (the
    /// window's last sample at the latest: the plan always allows a stop there).
    /// O(K^2) once. Only for a stream started with [`TimeScaler::over`].
    pub fn stop_soon(&mut self) {
        if self.ranged {
            self.come_to_rest();
        }
    }

    /// Pauses the stream on its path: it comes to rest as soon as the limits allow,
    /// at the nearest sample of the look-ahead window it can stop at (as
    /// [`TimeScaler::stop_soon`]), slowing along the path (never leaving it), and
    /// then repeats that rest as [`ScaleStatus::Finished`] until
    /// [`TimeScaler::resume`]. Not started yet or finished: at rest already, nothing
    /// changes. The unscaled grid ends here (the rest of the stream runs in path
    /// coordinates). O(K^2) once.
    pub fn pause<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<(), TimeScaleError> {
        self.resume_at_rest = false;
        if self.paused_end.is_some() {
            return Ok(());
        }
        if self.tick > 0 && self.finished.is_none() {
            if let Clock::Grid(_) = self.clock {
                // The next tick's place in path coordinates, as `next` switches.
                let offset = self.tau - self.knot(0)?.point.t;
                self.clock = Clock::Path { offset };
                self.walk(0.0)?;
                self.fill(program, adaptation)?;
            }
            self.paused_end = Some(self.end);
            self.come_to_rest();
        } else {
            self.paused_end = Some(self.end);
        }
        Ok(())
    }

    /// Whether the stream is at rest: not started, finished, or paused and come to
    /// rest (the filter's window too).
    pub fn at_rest(&self) -> bool {
        self.tick == 0 || (self.finished.is_some() && self.filter.at_rest())
    }

    /// Ends a pause ([`TimeScaler::pause`]): while still slowing, the window is
    /// planned anew to the stream's own end from the current speed (as
    /// [`TimeScaler::reload`]), or, where the path ahead does not admit that speed
    /// (a corner the rest would have been at), the stream comes to rest first and
    /// goes on from there at once; at rest, the stream starts again from rest at the
    /// sample where it stopped, within the limits as from a start. Refused (the
    /// scaler is then as before) only when the window cannot be planned. O(K).
    pub fn resume<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<(), TimeScaleError> {
        let Some(end) = self.paused_end.take() else {
            return Ok(());
        };
        let paused = self.end;
        self.end = end;
        let n = program.samples().len().min(end);
        let result = match self.finished {
            // Not started, or at the stream's own end: nothing to plan.
            _ if self.tick == 0 => Ok(()),
            Some(_) if self.first.saturating_add(1) >= n => Ok(()),
            // At the stream's own end (the unscaled grid ends there without passing
            // its last knots): nothing to resume, the jerk filter comes to rest.
            Some(done)
                if program
                    .samples()
                    .get(n.saturating_sub(1))
                    .is_none_or(|s| done.path_time >= s.sample.t) =>
            {
                Ok(())
            }
            Some(_) => self.start_from_rest(program, adaptation),
            None => {
                // On its rest sample already (the last step ended there), or a
                // speed the path ahead does not admit: at rest first.
                let on_rest = self.first.saturating_add(1) >= program.samples().len().min(paused);
                if on_rest || self.reload(program, adaptation).is_err() {
                    self.end = paused;
                    self.paused_end = Some(end);
                    self.resume_at_rest = true;
                }
                return Ok(());
            }
        };
        if result.is_err() {
            self.end = paused;
            self.paused_end = Some(end);
        }
        result
    }

    /// Plans the window from rest at its first sample (after a pause came to rest).
    fn start_from_rest<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<(), TimeScaleError> {
        let before = (self.knots.clone(), self.clock, self.step, self.tau);
        self.knots.clear();
        self.clock = Clock::Path { offset: 0.0 };
        let result = self.fill(program, adaptation).and_then(|()| {
            for knot in &mut self.knots {
                knot.zone = None;
                knot.entry_step = 0.0;
            }
            let short = self.too_short();
            self.knots.front_mut().ok_or(short)?.incoming = Velocity::REST;
            self.replan();
            let first = self.knot(0)?;
            let (step, t) = (first.entry_step, first.point.t);
            if step > 0.0 {
                self.step = step;
                self.tau = t;
                self.finished = None;
                // The rest was a tick of its own.
                self.tick = self.tick.saturating_add(1);
                Ok(())
            } else {
                Err(self.too_short())
            }
        });
        if result.is_err() {
            (self.knots, self.clock, self.step, self.tau) = before;
        }
        result
    }

    /// Comes to rest at the nearest sample of the window the limits allow.
    fn come_to_rest(&mut self) {
        if self.finished.is_some() || self.knots.len() < 2 {
            return;
        }
        let window = self.knots.clone();
        let end = self.end;
        for keep in 2..=window.len() {
            self.knots.clone_from(&window);
            while self.knots.len() > keep {
                let _ = self.knots.pop_back();
            }
            self.end = end.min(self.first.saturating_add(keep));
            self.replan_to_rest();
            if self.holds().is_ok() {
                return;
            }
        }
        // Not even at the window's end (rounding): the plan that stops there.
        self.knots = window;
        self.end = end.min(self.first.saturating_add(self.knots.len()));
        self.replan_to_rest();
    }

    /// Plans the window anew to come to rest at its last knot, the stream's end.
    fn replan_to_rest(&mut self) {
        for knot in &mut self.knots {
            knot.zone = None;
            knot.entry_step = 0.0;
        }
        let rest = self.leg(Velocity::REST);
        if let Some(last) = self.knots.back_mut() {
            last.outgoing = Some(rest);
        }
        self.replan();
    }

    /// Starts over (a new motion, or the same one after a re-adaptation).
    pub fn reset(&mut self) {
        if let Some(end) = self.paused_end.take() {
            self.end = end;
        }
        self.resume_at_rest = false;
        self.pass_pending = false;
        self.tick = 0;
        self.knots.clear();
        self.first = self.begin;
        self.clock = if self.ranged {
            Clock::Path { offset: 0.0 }
        } else {
            Clock::Grid(Cursor::default())
        };
        self.step = self.h;
        self.tau = 0.0;
        self.finished = None;
        self.filter.reset();
        self.filtered = FilterClock::default();
    }

    /// Loads the look-ahead window and plans it: what the first [`TimeScaler::next`]
    /// does otherwise, K samples' work at once (call it when a motion is accepted,
    /// outside the control tick, so that every tick costs the same).
    pub fn prime<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<(), TimeScaleError> {
        if self.tick != 0 {
            return Ok(());
        }
        self.fill(program, adaptation)?;
        // At rest before the start: the first step is the start zone's.
        self.step = self.knot(0)?.entry_step;
        if self.step > 0.0 {
            Ok(())
        } else {
            Err(self.too_short())
        }
    }

    /// The next tick's setpoint of `adaptation` of `program` (always the same pair
    /// between [`TimeScaler::reset`]s). With a jerk limit the stream is filtered
    /// ([`crate::method::smooth`]): every tick is then [`ScaleStatus::Slowed`] (it
    /// runs `(n - 1) / 2` ticks behind) and [`ScaleStatus::Finished`] comes once the
    /// filter is at rest at the path's end (or the pause's rest).
    pub fn next<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<ScaledTick, TimeScaleError> {
        let tick = self.next_unfiltered(program, adaptation)?;
        if self.filter.is_identity() {
            return Ok(tick);
        }
        let clock = &mut self.filtered;
        let t = if self.filter.is_empty() {
            tick.setpoint.t
        } else if tick.status == ScaleStatus::Finished {
            if let Some(rest) = clock.rest {
                return Ok(rest);
            }
            clock.draining = true;
            clock.last_t + self.h
        } else {
            clock.rest = None;
            if clock.draining {
                // Going on after a rest the filter took ticks to reach.
                clock.offset = clock.last_t + self.h - tick.setpoint.t;
                clock.draining = false;
            }
            tick.setpoint.t + clock.offset
        };
        let (mut setpoint, path_time) = self.filter.push(&tick.setpoint, tick.path_time);
        setpoint.t = t;
        clock.last_t = t;
        let mut out = ScaledTick {
            setpoint,
            path_time,
            status: ScaleStatus::Slowed,
        };
        if tick.status == ScaleStatus::Finished && self.filter.at_rest() {
            out.status = ScaleStatus::Finished;
            clock.rest = Some(out);
        }
        Ok(out)
    }

    fn next_unfiltered<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<ScaledTick, TimeScaleError> {
        if let Some(done) = self.finished {
            return Ok(done);
        }
        let samples = program.samples();
        let n = samples.len().min(self.end);
        let t0 = samples.first().map_or(0.0, |s| s.sample.t);
        let t_end = samples.last().map_or(t0, |s| s.sample.t);
        if self.tick == 0 {
            self.prime(program, adaptation)?;
        }
        let k = self.tick;
        let (tick, tau, at_end) = match &mut self.clock {
            Clock::Grid(cursor) => {
                let ticks = adaptation.resample_len(program, self.rate_hz)?;
                let last = k.saturating_add(1) >= ticks;
                let tau = if last {
                    t_end
                } else {
                    grid_time(t0, program.duration(), self.rate_hz, k)
                };
                let setpoint = adaptation.setpoint_at(program, cursor, tau)?;
                (
                    ScaledTick {
                        setpoint,
                        path_time: tau,
                        status: ScaleStatus::Unscaled,
                    },
                    tau,
                    last,
                )
            }
            Clock::Path { offset } => {
                let offset = *offset;
                let a = self.knot(0)?.point;
                let setpoint = match self.knots.get(1) {
                    Some(b) => {
                        let b = b.point;
                        let alpha = offset / (b.t - a.t);
                        Setpoint {
                            t: t0 + k as f32 / self.rate_hz,
                            pose: interpolate(&a.pose, &b.pose, alpha),
                            gripper: a.gripper + (b.gripper - a.gripper) * alpha,
                            segment: a.segment,
                        }
                    }
                    None => Setpoint {
                        t: t0 + k as f32 / self.rate_hz,
                        ..a
                    },
                };
                let tau = a.t + offset;
                (
                    ScaledTick {
                        setpoint,
                        path_time: tau,
                        status: ScaleStatus::Slowed,
                    },
                    tau,
                    self.first.saturating_add(1) >= n,
                )
            }
        };
        if at_end {
            let done = ScaledTick {
                status: ScaleStatus::Finished,
                ..tick
            };
            self.finished = Some(done);
            if self.resume_at_rest {
                // A pause's rest, resumed already: on from here.
                self.resume_at_rest = false;
                self.resume(program, adaptation)?;
                return Ok(ScaledTick {
                    status: ScaleStatus::Slowed,
                    ..tick
                });
            }
            return Ok(done);
        }
        self.tick = k.saturating_add(1);
        self.advance_window(tau);
        let step = self.plan(tau)?;
        self.step = step;
        self.tau = tau + step;
        let on_grid = matches!(self.clock, Clock::Grid(_)) && step >= self.h;
        if !on_grid {
            if let Clock::Grid(_) = self.clock {
                let offset = tau - self.knot(0)?.point.t;
                self.clock = Clock::Path { offset };
            }
            self.walk(step)?;
        }
        self.maintain(program, adaptation)?;
        Ok(tick)
    }

    /// The window's work of one tick, spread so that no tick does all of it: a
    /// sample entering the window on one tick, its backward pass on the next. The
    /// plan stays feasible meanwhile: entry steps only grow as the window moves on,
    /// so those of the pass before hold until the next one lands (the window is one
    /// knot shorter for a tick or two; the stream is no faster than it would be).
    fn maintain<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<(), TimeScaleError> {
        if self.pass_pending {
            self.replan();
        } else if self.load_one(program, adaptation)? {
            self.pass_pending = true;
        }
        Ok(())
    }

    /// Re-reads the window from `adaptation` after it changed under a running
    /// motion (a scene update, [`Adaptation::update`] from the current segment on),
    /// keeping the place on the path and the current speed, and replans. Refused
    /// with [`TimeScaleError::CannotSlowInTime`] when the changed path ahead cannot
    /// be kept within the limits from that speed: the scaler is then as before, for
    /// the old adaptation. O(K).
    pub fn reload<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<(), TimeScaleError> {
        if self.tick == 0 || self.finished.is_some() {
            return Ok(());
        }
        let before = self.knots.clone();
        self.knots.clear();
        let result = self.fill(program, adaptation).and_then(|()| self.holds());
        if result.is_err() {
            self.knots = before;
        }
        result
    }

    /// Whether the plan admits the current step at the next tick's path time.
    fn holds(&self) -> Result<(), TimeScaleError> {
        let (h, tau, step) = (self.h, self.tau, self.step);
        // The knot at or before `tau` (on the grid the window is still at the last
        // tick's).
        let i = self
            .knots
            .iter()
            .skip(1)
            .take_while(|k| k.point.t <= tau)
            .count();
        let a = self.knot(i)?;
        let Some(b) = self.knots.get(i.saturating_add(1)) else {
            return Ok(());
        };
        let late = |j: usize| TimeScaleError::CannotSlowInTime {
            sample: self.first.saturating_add(i).saturating_add(j),
        };
        // The segment under the tool itself may have become faster than the step.
        let cap = a.outgoing.ok_or_else(|| self.too_short())?.cap;
        if step > cap * ROUNDING {
            return Err(late(1));
        }
        if tau - a.point.t <= REACH * h {
            return if step <= a.entry_step * ROUNDING {
                Ok(())
            } else {
                Err(late(0))
            };
        }
        let target = b.entry_step;
        if step <= target * ROUNDING {
            return Ok(());
        }
        let room = b.point.t - REACH * h - tau;
        // The true braking rate: the plan keeps a margin below it.
        let rate = a.outgoing.ok_or_else(|| self.too_short())?.rate;
        if room > 0.0
            && tau + (step * step - target * target) / (2.0 * rate) <= b.point.t - REACH * h
        {
            Ok(())
        } else {
            Err(late(1))
        }
    }

    /// The scaled duration: wall time from the first to the last setpoint, running
    /// a fresh scaler over the whole path (O(ticks)).
    pub fn duration<const N: usize, const M: usize, const S: usize>(
        limits: &TimeLimits,
        rate_hz: f32,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<f32, TimeScaleError> {
        let mut scaler = TimeScaler::<K>::new(limits, rate_hz)?;
        let t0 = program.samples().first().map_or(0.0, |s| s.sample.t);
        loop {
            let tick = scaler.next(program, adaptation)?;
            if tick.status == ScaleStatus::Finished {
                return Ok(tick.setpoint.t - t0);
            }
        }
    }

    fn too_short(&self) -> TimeScaleError {
        TimeScaleError::WindowTooShort {
            capacity: K,
            sample: self.first.saturating_add(1),
        }
    }

    fn knot(&self, i: usize) -> Result<&Knot, TimeScaleError> {
        self.knots.get(i).ok_or(TimeScaleError::WindowTooShort {
            capacity: K,
            sample: self.first.saturating_add(i),
        })
    }

    /// Loads samples until the window is full or the path ends, then replans.
    fn fill<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<(), TimeScaleError> {
        let mut loaded = false;
        while self.load_one(program, adaptation)? {
            loaded = true;
        }
        if loaded || self.pass_pending {
            self.replan();
        }
        Ok(())
    }

    /// Loads the next sample into the window if there is room and the path goes
    /// on; whether it did. Its zone and entry step wait for the backward pass.
    fn load_one<const N: usize, const M: usize, const S: usize>(
        &mut self,
        program: &Program<N, M, S>,
        adaptation: &Adaptation<M, S>,
    ) -> Result<bool, TimeScaleError> {
        let n = program.samples().len().min(self.end);
        let j = self.first.saturating_add(self.knots.len());
        if self.knots.is_full() || j >= n {
            return Ok(false);
        }
        {
            let point = adaptation.sample(program, j)?;
            let within = |v: f32| v.abs() < FILTER_RANGE;
            if !(point.pose.position.iter().all(|&v| within(v)) && within(point.gripper)) {
                return Err(TimeScaleError::OutOfRange { sample: j });
            }
            let incoming = match self.knots.back() {
                Some(last) => {
                    let v = segment_velocity(&last.point, &point, j.saturating_sub(1))?;
                    let leg = self.leg(v);
                    if let Some(last) = self.knots.back_mut() {
                        last.outgoing = Some(leg);
                    }
                    v
                }
                // At rest before the path; reloaded mid-path, from the sample before.
                None => match j.checked_sub(1).filter(|_| j > self.begin) {
                    Some(i) => segment_velocity(&adaptation.sample(program, i)?, &point, i)?,
                    None => Velocity::REST,
                },
            };
            let outgoing = (j.saturating_add(1) == n).then(|| self.leg(Velocity::REST));
            let knot = Knot {
                point,
                incoming,
                outgoing,
                zone: None,
                entry_step: 0.0,
            };
            Ok(self.knots.push_back(knot).is_ok())
        }
    }

    /// Drops the window's first knot (the path has passed the next); the window is
    /// refilled by [`TimeScaler::maintain`].
    fn pass_knot(&mut self) {
        let _ = self.knots.pop_front();
        self.first = self.first.saturating_add(1);
    }

    /// Drops the knots behind `tau` (keeping the one at or before it) and refills.
    fn advance_window(&mut self, tau: f32) {
        if let Clock::Grid(_) = self.clock {
            while self.knots.get(1).is_some_and(|k| k.point.t <= tau) {
                self.pass_knot();
            }
        }
    }

    /// Moves the path coordinates on by `step`, across knots as needed.
    fn walk(&mut self, step: f32) -> Result<(), TimeScaleError> {
        let Clock::Path { offset } = self.clock else {
            return Ok(());
        };
        let mut offset = offset + step;
        loop {
            let a = self.knot(0)?.point.t;
            let Some(b) = self.knots.get(1).map(|k| k.point.t) else {
                // The path's end.
                offset = 0.0;
                break;
            };
            if offset < b - a {
                break;
            }
            offset -= b - a;
            self.pass_knot();
        }
        self.clock = Clock::Path { offset };
        Ok(())
    }

    /// A segment of velocity `v` with its caps.
    fn leg(&self, velocity: Velocity) -> Leg {
        let (cap, rate) = self.segment_caps(&velocity);
        Leg {
            velocity,
            cap,
            rate,
        }
    }

    /// The segment's speed cap (as a step) and braking rate (step change per tick).
    fn segment_caps(&self, v: &Velocity) -> (f32, f32) {
        let (l, h) = (&self.limits, self.h);
        let (speed, angular) = (norm(v.linear), norm(v.angular));
        let cap = h * math::min(
            math::min(
                ratio(l.max_speed, speed),
                ratio(l.max_angular_speed, angular),
            ),
            1.0,
        );
        let share = self.free_share();
        let rate = math::min(
            math::min(
                h * h * ratio(l.max_acceleration * share, speed),
                h * h * ratio(l.max_angular_acceleration * share, angular),
            ),
            h,
        );
        (cap, rate)
    }

    /// The share of the acceleration limits that speed changes between knots may
    /// use: all of it without a corner blend; half with one, the other half is the
    /// corners' (the blend averages a corner's velocity change over its `b` ticks:
    /// what a window of `b` ticks can see, the changes between knots, at most
    /// `b A h / 2`, and the corners, at most `b A h / 2` by their junction caps, is
    /// at most `b A h`, so the blended acceleration stays within `A`).
    fn free_share(&self) -> f32 {
        if self.blend > 1 {
            0.5
        } else {
            1.0
        }
    }

    /// Knot `m`'s zone cap, `None` while the window does not reach `2r` (with a
    /// corner blend of `b` ticks: `b h`) past it.
    fn zone_cap(&self, m: usize) -> Option<f32> {
        let (l, h) = (&self.limits, self.h);
        let knot = self.knots.get(m)?;
        let t = knot.point.t;
        let mut cap = math::min(h, self.segment_caps(&knot.incoming).0);
        let from_m = || (m..self.knots.len()).filter_map(|i| self.knots.get(i));
        for later in from_m() {
            if later.point.t - t > 2.0 * REACH * h {
                break;
            }
            // Unknown only for the window's last knot, not the path's end.
            cap = math::min(cap, later.outgoing?.cap);
        }
        let jumps = junction_sum(
            from_m().map_while(|k| {
                k.outgoing
                    .map(|out| (k.point.t, Jump::between(&k.incoming, &out.velocity)))
            }),
            t,
            h,
        );
        let junction = if self.blend > 1 {
            // Blended: every window of `b` ticks spans at most `b h` of path time;
            // the knots within that of this one, on either side, share half of the
            // window's budget `b A h` (weighted by their steps, which this cap
            // bounds for each of them).
            let b = self.blend as f32;
            let horizon = b * REACH * h;
            // Every knot within the horizon after this one is in the window (or
            // the path ends there).
            let last = self.knots.back()?;
            if !(last.point.t - t > horizon || last.outgoing.is_some()) {
                return None;
            }
            // The knots are in time order: only those around `m` (O(1) each by
            // index, not a walk over the whole window).
            let before = (0..=m)
                .rev()
                .map_while(|i| self.knots.get(i).filter(|k| t - k.point.t <= horizon));
            let after = (m + 1..self.knots.len())
                .map_while(|i| self.knots.get(i).filter(|k| k.point.t - t <= horizon));
            let jumps = before.chain(after).fold(Jump::default(), |sum, k| {
                let out = k.outgoing.map_or(Velocity::REST, |o| o.velocity);
                let j = Jump::between(&k.incoming, &out);
                Jump {
                    linear: sum.linear + j.linear,
                    angular: sum.angular + j.angular,
                }
            });
            let budget = 0.5 * b * h;
            math::min(
                h * ratio(l.max_acceleration * budget, jumps.linear),
                h * ratio(l.max_angular_acceleration * budget, jumps.angular),
            )
        } else {
            math::min(
                h * ratio(l.max_acceleration * h, jumps.linear),
                h * ratio(l.max_angular_acceleration * h, jumps.angular),
            )
        };
        Some(math::min(cap, junction))
    }

    /// The backward pass: every knot's entry step, from a stop at the window's end.
    /// Entry steps only grow as the window moves on; the pass stops at the first
    /// knot whose step (and zone) it leaves as they were: all before it follow from it.
    fn replan(&mut self) {
        self.pass_pending = false;
        let h = self.h;
        // Zones become known in time order: the unknown ones are at the back.
        let unknown = self
            .knots
            .iter()
            .rev()
            .take_while(|k| k.zone.is_none())
            .count();
        let known = self.knots.len() - unknown;
        for m in known..self.knots.len() {
            let zone = self.zone_cap(m);
            if let Some(slot) = self.knots.get_mut(m) {
                slot.zone = zone;
            }
        }
        let (reach, zone_reach) = (REACH * h, 2.0 * REACH * h);
        let mut next: Option<(f32, f32)> = None; // (entry time of the next zone, its step)
        for (m, knot) in self.knots.iter_mut().enumerate().rev() {
            let zone = knot.zone.unwrap_or(0.0);
            let t = knot.point.t;
            let step = match (next, knot.outgoing) {
                (Some((entry, after)), Some(leg)) => {
                    let gap = entry - (t + zone_reach);
                    if gap > 0.0 {
                        // Brakes by `rate` a tick over the free stretch to `after`.
                        let rate = leg.rate * PLAN;
                        math::min(zone, math::sqrt(after * after + 2.0 * rate * gap))
                    } else {
                        math::min(zone, after)
                    }
                }
                // The path's end: at rest after it.
                (None, Some(_)) => zone,
                // The window's last knot: stop before it.
                _ => 0.0,
            };
            if m < known && knot.entry_step.to_bits() == step.to_bits() {
                break;
            }
            knot.entry_step = step;
            next = Some((t - reach, step));
        }
    }

    /// The step `delta_k` from path time `tau` (knot 0 at or before it).
    fn plan(&self, tau: f32) -> Result<f32, TimeScaleError> {
        let h = self.h;
        let a = self.knot(0)?;
        let Some(b) = self.knots.get(1) else {
            return Ok(self.step);
        };
        let frozen = tau - a.point.t <= REACH * h || b.point.t - tau <= REACH * h;
        if frozen {
            return Ok(self.step);
        }
        let Leg { cap, rate, .. } = a.outgoing.ok_or_else(|| self.too_short())?;
        let target = b.entry_step;
        if !(target > 0.0) {
            return Err(self.too_short());
        }
        let room = b.point.t - REACH * h - tau;
        let plan = rate * PLAN;
        let braking = -plan + math::sqrt(plan * plan + target * target + 2.0 * plan * room);
        let step = math::min(
            math::min(math::min(h, cap), self.step + rate),
            math::max(target, braking),
        );
        // Never brake harder than allowed (only rounding could ask for it).
        Ok(math::max(step, self.step - rate))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_must_be_positive_and_finite() {
        assert_eq!(period(1000.0), Ok(0.001));
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            assert_eq!(period(bad), Err(TimeScaleError::BadRate), "{bad}");
        }
    }

    #[test]
    fn junction_sum_counts_the_knots_a_frozen_window_can_cross() {
        let h = 0.001;
        let jump = |linear| Jump {
            linear,
            angular: 0.0,
        };
        let knots = [(1.0, jump(1.0)), (1.0015, jump(2.0)), (1.0021, jump(4.0))];
        // Within 2 r = 2.0078 h of the first: the first two.
        assert_eq!(junction_sum(knots.iter().copied(), 1.0, h).linear, 3.0);
        assert_eq!(
            junction_sum(knots.iter().copied().skip(1), 1.0015, h).linear,
            6.0
        );
    }
}
