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
//! bounded. The cost is `O(n)` additions per tick and one square root, no
//! trigonometry. Re-planning the scaler's profile as an S-curve (ruckig's approach)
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

/// One box filter: the mean of the last `width` entries.
#[derive(Clone, Debug)]
struct Stage {
    width: usize,
    entries: Deque<Entry, SMOOTHING_CAPACITY>,
    /// How many of the newest entries equal the newest one (up to `width`).
    repeats: usize,
}

impl Stage {
    fn new(width: usize) -> Self {
        Stage {
            width: width.clamp(1, SMOOTHING_CAPACITY),
            entries: Deque::new(),
            repeats: 0,
        }
    }

    fn reset(&mut self) {
        self.entries.clear();
        self.repeats = 0;
    }

    fn at_rest(&self) -> bool {
        self.entries.is_empty() || self.repeats >= self.width
    }

    /// Pushes `entry` and returns the mean (the entry itself at rest). The first
    /// push fills the window. O(width).
    fn push(&mut self, entry: Entry) -> Entry {
        if self.width == 1 {
            return entry;
        }
        let q = entry.orientation;
        let aligned = match self.entries.back() {
            Some(prev) if dot(&prev.orientation, &q) < 0.0 => Entry {
                orientation: [-q[0], -q[1], -q[2], -q[3]],
                ..entry
            },
            _ => entry,
        };
        if self.entries.is_empty() {
            for _ in 0..self.width {
                let _ = self.entries.push_back(aligned);
            }
            self.repeats = self.width;
        } else {
            self.repeats = if self.entries.back() == Some(&aligned) {
                self.repeats.saturating_add(1).min(self.width)
            } else {
                1
            };
            while self.entries.len() >= self.width {
                let _ = self.entries.pop_front();
            }
            let _ = self.entries.push_back(aligned);
        }
        if self.repeats >= self.width {
            return entry;
        }
        // The mean as the newest entry plus the mean of the differences from it:
        // the differences are small, so their rounding is too (a plain sum of 16
        // coordinates near 1 m rounds by about 1e-6 m, a step of 1 mm/s at 1 kHz
        // where the window comes to rest), and at rest it is the entry exactly.
        let flat = |e: &Entry| {
            [
                e.position[0],
                e.position[1],
                e.position[2],
                e.orientation[0],
                e.orientation[1],
                e.orientation[2],
                e.orientation[3],
                e.gripper,
                e.path_time,
            ]
        };
        let reference = flat(&aligned);
        let mut sum = [0.0f32; 9];
        for e in &self.entries {
            for ((s, v), r) in sum.iter_mut().zip(flat(e)).zip(reference) {
                *s += v - r;
            }
        }
        let inverse = 1.0 / self.width as f32;
        for (s, r) in sum.iter_mut().zip(reference) {
            *s = r + *s * inverse;
        }
        let [x, y, z, qw, qx, qy, qz, gripper, tau] = sum;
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
        let segment = self
            .entries
            .get(self.entries.len() / 2)
            .map_or(entry.segment, |e| e.segment);
        Entry {
            position: [x, y, z],
            orientation,
            gripper,
            path_time: tau,
            segment,
        }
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
/// assert!((moved.pose.position[0] - 0.001).abs() < 1e-9);
/// for _ in 0..3 {
///     filter.push(&at(0.004), 0.001);
/// }
/// assert!(filter.at_rest());
/// assert_eq!(filter.push(&at(0.004), 0.001).0, at(0.004));
/// ```
#[derive(Clone, Debug)]
pub struct JerkFilter {
    blend: Stage,
    jerk: Stage,
    /// The newest two unfiltered setpoints (for braking).
    newest: Option<(Pose, Pose)>,
}

impl JerkFilter {
    /// A corner blend over `blend` setpoints, then a jerk filter over `width` (each
    /// clamped to `1..=SMOOTHING_CAPACITY`; 1 and 1 pass every setpoint through).
    pub fn new(blend: usize, width: usize) -> Self {
        JerkFilter {
            blend: Stage::new(blend),
            jerk: Stage::new(width),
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
        let b = if self.blend.width > 1 {
            self.blend.width as f32
        } else {
            0.0
        };
        let n = self.jerk.width as f32;
        let jerk = if self.jerk.width > 1 {
            h * h * (n * n + 5.0) / 24.0
        } else {
            0.0
        };
        acceleration * (b * b * h * h / 8.0 + jerk)
    }

    /// The jerk filter's window, setpoints.
    pub fn width(&self) -> usize {
        self.jerk.width
    }

    /// The corner blend's window, setpoints.
    pub fn blend(&self) -> usize {
        self.blend.width
    }

    /// Whether it passes every setpoint through unchanged.
    pub fn is_identity(&self) -> bool {
        self.blend.width == 1 && self.jerk.width == 1
    }

    /// Forgets the windows (a new motion: at rest before its first setpoint).
    pub fn reset(&mut self) {
        self.blend.reset();
        self.jerk.reset();
        self.newest = None;
    }

    /// Whether nothing was pushed since the last reset.
    pub fn is_empty(&self) -> bool {
        self.newest.is_none()
    }

    /// Whether both windows hold one setpoint only (or nothing yet): the output is
    /// that setpoint and the filtered motion is at rest.
    pub fn at_rest(&self) -> bool {
        self.blend.at_rest() && self.jerk.at_rest()
    }

    /// The newest setpoint pushed and the one before it (`tool2world`), for a
    /// motion that goes on from the unfiltered stream's velocity (braking).
    pub fn newest(&self) -> Option<(Pose, Pose)> {
        self.newest
    }

    /// Pushes the next setpoint (and its path time) and returns the filtered one at
    /// `setpoint.t`, with the segment of the windows' middle. The first push fills
    /// the windows (at rest before it). O(blend + width).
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
        let out = self.jerk.push(self.blend.push(entry));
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
