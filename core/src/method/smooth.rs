//! Jerk limiting of a setpoint stream: a moving average (box filter) of the last
//! `n` setpoints, the same code behind the host's and the device's time scaler
//! ([`crate::TimeScaler`]) and the device's braking.
//!
//! Why a box filter after the scaler. The scaler bounds the finite-difference
//! acceleration `a_k = (p_(k+1) - 2 p_k + p_(k-1)) / h^2` by `A`, but switches it
//! within a tick (at a knot, where braking starts). The mean of the last `n`
//! positions has the acceleration `(1/n) sum a_(k-j)`, so its jerk is
//! `(a_k - a_(k-n)) / (n h)`, at most `2 A / (n h)`: a width of
//! `n = ceil(2 A / (J h))` bounds the jerk by `J`, in exact arithmetic, whatever
//! the scaler did. Speed and acceleration stay within their limits (a mean of
//! values within a ball stays in it), the motion is delayed by `(n - 1) / 2` ticks
//! and lasts `n - 1` ticks longer (4 ms for a Franka Panda at 1 kHz), and it leaves
//! the scaled path by at most `A h^2 (n^2 - 1) / 24` ([`JerkFilter::deviation_bound`],
//! 8 um for the Panda): a centred mean of a curve whose second difference is
//! bounded. The cost is O(1) per tick whatever `n` (running sums in fixed point,
//! exact, so they never drift: 2^-27 m steps, within [`FILTER_RANGE`] of the
//! origin; the path time is the middle entry's) and one square root, no trigonometry. Re-planning the scaler's profile as an S-curve (ruckig's approach)
//! would keep the timing closer by those few ticks but costs a jerk-limited
//! backward pass per knot; measured against the 1.15 x duration budget, the filter's
//! `n - 1` ticks are under 0.3 % of a RAIL motion (docs/design.md).
//!
//! Orientations are averaged as quaternions (each stored in the hemisphere of the
//! one before it) and normalised: for the rotations within a window of a few ticks
//! (milliradians) this is the rotation mean to second order.
//!
//! At rest (the window holds one setpoint `n` times) the output *is* that setpoint,
//! bit for bit, so a stream still ends exactly at the path's end and a pause rests
//! exactly on the path.

use heapless::Deque;

use crate::math;
use crate::method::pose::Pose;
use crate::method::reproduce::Setpoint;

/// Most setpoints the filter averages (its window at the tightest jerk limit).
pub const SMOOTHING_CAPACITY: usize = 16;

/// Share of the jerk limit the filter's width plans with: the rest is headroom for
/// the `f32` rounding of the setpoints (a few ulp of a coordinate over `h^3`: about
/// 250 m/s^3 at 1 kHz near 1 m).
pub const JERK_PLAN: f32 = 0.9;

/// Fixed-point step of the windows' running sums for positions, quaternion
/// components and gripper widths: 2^-27 (7.5 nm). A power of two, so an `f32` of at
/// least 1/8 converts exactly; the range is [`FILTER_RANGE`].
const LENGTH_SCALE: f32 = (1u32 << 27) as f32;

/// Largest coordinate, quaternion component or gripper width the filter averages
/// (metres): `2^31` fixed-point steps. The time scaler refuses a path beyond it
/// ([`crate::TimeScaleError::OutOfRange`]).
pub const FILTER_RANGE: f32 = 16.0;
/// Components averaged: position (3), orientation (4), gripper. The path time and
/// the segment are the middle entry's (monotone as the stream's, and exact).
const COMPONENTS: usize = 8;

/// One setpoint in the filter's window.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Entry {
    position: [f32; 3],
    /// In the hemisphere of the entry before it.
    orientation: [f32; 4],
    gripper: f32,
    path_time: f32,
    segment: u16,
}

impl Entry {
    fn flat(&self) -> [f32; COMPONENTS] {
        let ([x, y, z], [qw, qx, qy, qz]) = (self.position, self.orientation);
        [x, y, z, qw, qx, qy, qz, self.gripper]
    }

    /// In fixed point (saturating outside the range; `as` rounds toward zero).
    fn fixed(&self) -> [i32; COMPONENTS] {
        self.flat().map(|v| (v * LENGTH_SCALE) as i32)
    }
}

/// Entries the cascade keeps: `blend + width + 1` at the widest.
const HISTORY: usize = 2 * SMOOTHING_CAPACITY + 1;

/// The two box filters in cascade, as one weighted mean: with `B_k` the sum of
/// the last `blend` entries `e`, the output is `(1 / (blend width))` times the
/// sum of the last `width` values of `B`, kept as exact running sums of
/// fixed-point values: `B_k = B_(k-1) + e_k - e_(k-blend)`, its value `width`
/// pushes ago `L_k = L_(k-1) + e_(k-width) - e_(k-width-blend)`, the total
/// `T_k = T_(k-1) + B_k - L_k`. O(1) a push whatever the widths, no drift however
/// long it runs, one division and one normalisation for both filters.
#[derive(Clone, Debug)]
struct Cascade {
    blend: usize,
    width: usize,
    /// The latest entries in fixed point with their path times and segments, oldest
    /// first: full from the first push on (the output reads the last
    /// `blend + width + 1`; a full deque costs no more a push than a shorter one).
    history: Deque<([i32; COMPONENTS], f32, u16), HISTORY>,
    /// `B_k`, the blend's window sum.
    blended: [i64; COMPONENTS],
    /// `L_k`, the blend's window sum `width` pushes ago.
    lagged: [i64; COMPONENTS],
    /// `T_k`, the sum of the last `width` window sums.
    total: [i64; COMPONENTS],
    /// The newest entry (its orientation aligned); `None` when empty.
    newest: Option<Entry>,
    /// How many of the newest entries equal the newest one (up to the
    /// `blend + width - 1` the output depends on).
    repeats: usize,
}

impl Cascade {
    fn new(blend: usize, width: usize) -> Self {
        Cascade {
            blend: blend.clamp(1, SMOOTHING_CAPACITY),
            width: width.clamp(1, SMOOTHING_CAPACITY),
            history: Deque::new(),
            blended: [0; COMPONENTS],
            lagged: [0; COMPONENTS],
            total: [0; COMPONENTS],
            newest: None,
            repeats: 0,
        }
    }

    /// Pushes the output depends on.
    fn span(&self) -> usize {
        self.blend + self.width - 1
    }

    fn reset(&mut self) {
        self.history.clear();
        self.newest = None;
        self.repeats = 0;
    }

    fn at_rest(&self) -> bool {
        self.newest.is_none() || self.repeats >= self.span()
    }

    /// The fixed-point entry `back` pushes before the newest (the oldest kept
    /// before the history is full).
    fn back(&self, back: usize) -> [i32; COMPONENTS] {
        let index = self.history.len().saturating_sub(1).saturating_sub(back);
        self.history.get(index).map_or([0; COMPONENTS], |e| e.0)
    }

    /// Pushes `entry` and returns the filtered entry (the entry itself at rest).
    /// The first push fills the history. O(1).
    fn push(&mut self, entry: Entry) -> Entry {
        let q = entry.orientation;
        let aligned = match &self.newest {
            Some(prev) if dot(&prev.orientation, &q) < 0.0 => Entry {
                orientation: [-q[0], -q[1], -q[2], -q[3]],
                ..entry
            },
            _ => entry,
        };
        let fixed = aligned.fixed();
        let (blend, width) = (self.blend, self.width);
        let pushed = (fixed, aligned.path_time, aligned.segment);
        if self.newest.is_none() {
            self.history.clear();
            while self.history.push_back(pushed).is_ok() {}
            self.blended = fixed.map(|v| i64::from(v) * blend as i64);
            self.lagged = self.blended;
            self.total = self.blended.map(|v| v * width as i64);
            self.repeats = self.span();
        } else {
            self.repeats = if self.newest == Some(aligned) {
                self.repeats.saturating_add(1).min(self.span())
            } else {
                1
            };
            if self.history.len() > blend + width {
                let _ = self.history.pop_front();
            }
            let _ = self.history.push_back(pushed);
            let leaving = self.back(blend);
            let lag_entering = self.back(width);
            let lag_leaving = self.back(width + blend);
            for c in 0..COMPONENTS {
                let at = |e: &[i32; COMPONENTS]| i64::from(e.get(c).copied().unwrap_or(0));
                if let (Some(b), Some(l), Some(t)) = (
                    self.blended.get_mut(c),
                    self.lagged.get_mut(c),
                    self.total.get_mut(c),
                ) {
                    *b += at(&fixed) - at(&leaving);
                    *l += at(&lag_entering) - at(&lag_leaving);
                    *t += *b - *l;
                }
            }
        }
        self.newest = Some(aligned);
        if self.repeats >= self.span() {
            return entry;
        }
        // The mean as the newest entry plus the mean of the differences from it:
        // exact integers up to the final scaling, so the output rounds as little as
        // the newest entry's own coordinates (a sum of floats near 1 m would round
        // by about 1e-6 m, a step of 1 mm/s at 1 kHz), and at rest it is the entry.
        let count = (blend * width) as i64;
        // From `usize`: an `i64` conversion is a library call on a 32-bit part.
        let inverse = 1.0 / (blend * width) as f32;
        let mut mean = [0.0f32; COMPONENTS];
        let unit = inverse / LENGTH_SCALE;
        for (((m, r), s), n) in mean
            .iter_mut()
            .zip(aligned.flat())
            .zip(self.total.iter())
            .zip(fixed)
        {
            *m = r + narrow(*s - i64::from(n) * count) * unit;
        }
        let [x, y, z, qw, qx, qy, qz, gripper] = mean;
        let norm = math::sqrt(qw * qw + qx * qx + qy * qy + qz * qz);
        // Same hemisphere as the input (the window's chain may have flipped it).
        let sign = if qw * q[0] + qx * q[1] + qy * q[2] + qz * q[3] < 0.0 {
            -1.0
        } else {
            1.0
        };
        let orientation = if norm > 0.0 {
            let k = sign / norm;
            [qw * k, qx * k, qy * k, qz * k]
        } else {
            q
        };
        // The entry in the middle of both windows (the output's delay): its path
        // time is the windows' weighted mean where the path time runs evenly, within
        // half a tick otherwise, and monotone as the stream's.
        let delay = (blend - 1 - blend / 2) + (width - 1 - width / 2);
        let index = self.history.len().saturating_sub(1).saturating_sub(delay);
        let (tau, segment) = self
            .history
            .get(index)
            .map_or((entry.path_time, entry.segment), |e| (e.1, e.2));
        Entry {
            position: [x, y, z],
            orientation,
            gripper,
            path_time: tau,
            segment,
        }
    }
}

/// A window's sum of differences as an `f32`: the hardware conversion from `i32`
/// where it fits (always, but for a window spread over metres in a few ticks; a
/// plain `i64` conversion is a library call on a 32-bit part), else from its two
/// halves (rounded twice: a few ulp, only there).
#[inline]
fn narrow(v: i64) -> f32 {
    match i32::try_from(v) {
        Ok(v) => v as f32,
        Err(_) => ((v >> 32) as i32) as f32 * (1u64 << 32) as f32 + (v as u32) as f32,
    }
}

/// Two box filters in cascade (see the module documentation): the corner blend,
/// `blend` setpoints wide, then the jerk filter, `width` wide.
///
/// ```
/// use teachonce_core::method::smooth::JerkFilter;
/// use teachonce_core::{Pose, Setpoint};
/// let at = |x: f32| Setpoint {
///     t: 0.0,
///     pose: Pose { position: [x, 0.0, 0.3], orientation: [1.0, 0.0, 0.0, 0.0] },
///     gripper: 0.0,
///     segment: 0,
/// };
/// let mut filter = JerkFilter::new(1, 4);
/// assert_eq!(filter.push(&at(0.0), 0.0).0, at(0.0)); // at rest before the first
/// let (moved, _) = filter.push(&at(0.004), 0.001); // a 4 mm step, averaged over 4
/// assert!((moved.pose.position[0] - 0.001).abs() < 1e-8); // the 2^-27 m fixed point
/// for _ in 0..3 {
///     filter.push(&at(0.004), 0.001);
/// }
/// assert!(filter.at_rest());
/// assert_eq!(filter.push(&at(0.004), 0.001).0, at(0.004));
/// ```
#[derive(Clone, Debug)]
pub struct JerkFilter {
    cascade: Cascade,
    /// The newest two unfiltered setpoints (for braking).
    newest: Option<(Pose, Pose)>,
}

impl JerkFilter {
    /// A corner blend over `blend` setpoints, then a jerk filter over `width` (each
    /// clamped to `1..=SMOOTHING_CAPACITY`; 1 and 1 pass every setpoint through).
    pub fn new(blend: usize, width: usize) -> Self {
        JerkFilter {
            cascade: Cascade::new(blend, width),
            newest: None,
        }
    }

    /// The width that bounds the jerk of a stream with accelerations within
    /// `acceleration` by `jerk` at the control period `h` (linear or angular):
    /// `ceil(2 A / (JERK_PLAN J h))`, 1 without a jerk limit, `None` when it exceeds
    /// [`SMOOTHING_CAPACITY`] (then the acceleration must be planned lower:
    /// [`JerkFilter::acceleration_for`]).
    pub fn width_for(acceleration: f32, jerk: f32, h: f32) -> Option<usize> {
        if jerk == f32::INFINITY {
            return Some(1);
        }
        let n = libm::ceilf(2.0 * acceleration / (JERK_PLAN * jerk * h));
        if n <= 1.0 {
            Some(1)
        } else if n <= SMOOTHING_CAPACITY as f32 {
            Some(n as usize)
        } else {
            None
        }
    }

    /// The largest acceleration that a jerk filter of `width` keeps within `jerk`
    /// at the control period `h`: `JERK_PLAN J h n / 2`.
    pub fn acceleration_for(width: usize, jerk: f32, h: f32) -> f32 {
        JERK_PLAN * jerk * h * width as f32 / 2.0
    }

    /// How far the filtered stream may leave the path, metres (or radians), when
    /// its accelerations are within `acceleration` at the control period `h` (the
    /// scaler's windowed bound with a blend, [`crate::TimeScaler`]):
    /// `A (b h)^2 / 8` for the blend of `b` setpoints and `A h^2 (n^2 + 5) / 24`
    /// for the jerk filter of `n`.
    pub fn deviation_bound(&self, acceleration: f32, h: f32) -> f32 {
        let b = if self.cascade.blend > 1 {
            self.cascade.blend as f32
        } else {
            0.0
        };
        let n = self.cascade.width as f32;
        let jerk = if self.cascade.width > 1 {
            h * h * (n * n + 5.0) / 24.0
        } else {
            0.0
        };
        acceleration * (b * b * h * h / 8.0 + jerk)
    }

    /// The jerk filter's window, setpoints.
    pub fn width(&self) -> usize {
        self.cascade.width
    }

    /// The corner blend's window, setpoints.
    pub fn blend(&self) -> usize {
        self.cascade.blend
    }

    /// Whether it passes every setpoint through unchanged.
    pub fn is_identity(&self) -> bool {
        self.cascade.blend == 1 && self.cascade.width == 1
    }

    /// Forgets the windows (a new motion: at rest before its first setpoint).
    pub fn reset(&mut self) {
        self.cascade.reset();
        self.newest = None;
    }

    /// Whether nothing was pushed since the last reset.
    pub fn is_empty(&self) -> bool {
        self.newest.is_none()
    }

    /// Whether both windows hold one setpoint only (or nothing yet): the output is
    /// that setpoint and the filtered motion is at rest.
    pub fn at_rest(&self) -> bool {
        self.cascade.at_rest()
    }

    /// The newest setpoint pushed and the one before it (`tool2world`), for a
    /// motion that goes on from the unfiltered stream's velocity (braking).
    pub fn newest(&self) -> Option<(Pose, Pose)> {
        self.newest
    }

    /// Pushes the next setpoint (and its path time) and returns the filtered one at
    /// `setpoint.t`, with the segment of the windows' middle. The first push fills
    /// the windows (at rest before it). O(1).
    pub fn push(&mut self, setpoint: &Setpoint, path_time: f32) -> (Setpoint, f32) {
        self.newest = Some((
            self.newest.map_or(setpoint.pose, |(_, last)| last),
            setpoint.pose,
        ));
        if self.is_identity() {
            return (*setpoint, path_time);
        }
        let entry = Entry {
            position: setpoint.pose.position,
            orientation: setpoint.pose.orientation,
            gripper: setpoint.gripper,
            path_time,
            segment: setpoint.segment,
        };
        let out = self.cascade.push(entry);
        if self.at_rest() {
            return (*setpoint, path_time);
        }
        (
            Setpoint {
                t: setpoint.t,
                pose: Pose {
                    position: out.position,
                    orientation: out.orientation,
                },
                gripper: out.gripper,
                segment: out.segment,
            },
            out.path_time,
        )
    }
}

fn dot(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}
