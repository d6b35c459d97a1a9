//! Peak linear and angular speed and acceleration of a trajectory, by finite
//! differences, as a streaming meter (O(1) memory) so the device can run it too.

use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::math;
use crate::method::pose::{rotation_between, Pose};

/// Peaks of a trajectory: m/s, rad/s, m/s², rad/s².
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MotionStats {
    /// Peak tool speed, m/s.
    pub peak_speed: f32,
    /// Peak angular speed, rad/s.
    pub peak_angular_speed: f32,
    /// Peak linear acceleration, m/s².
    pub peak_acceleration: f32,
    /// Peak angular acceleration, rad/s².
    pub peak_angular_acceleration: f32,
}

impl MotionStats {
    /// Element-wise ratio `self / reference` (0 where the reference is 0).
    pub fn ratio_to(&self, reference: &MotionStats) -> MotionStats {
        let r = |a: f32, b: f32| if b > 0.0 { a / b } else { 0.0 };
        MotionStats {
            peak_speed: r(self.peak_speed, reference.peak_speed),
            peak_angular_speed: r(self.peak_angular_speed, reference.peak_angular_speed),
            peak_acceleration: r(self.peak_acceleration, reference.peak_acceleration),
            peak_angular_acceleration: r(
                self.peak_angular_acceleration,
                reference.peak_angular_acceleration,
            ),
        }
    }
}

/// Speeds between two consecutive samples, at their midpoint in time.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Speeds {
    /// Midpoint of the two samples' times, s.
    pub t: f32,
    /// Tool speed, m/s.
    pub linear: f32,
    /// Angular speed, rad/s.
    pub angular: f32,
}

/// `*peak = math::max(*peak, value)` for a peak that is not NaN (it starts at 0 and
/// only ever takes a larger value), which spares `max`'s NaN test.
#[inline(always)]
fn raise(peak: &mut f32, value: f32) {
    if value > *peak {
        *peak = value;
    }
}

/// [`raise`] to the square root of `square`, with `peak_square` the square whose root
/// `peak` is: the root is taken only when the peak rises. The same peaks: the square
/// root is monotone, so a larger root needs a larger square, and a larger square
/// whose root rounds to the peak raises it to itself.
#[inline(always)]
fn raise_root(peak: &mut f32, peak_square: &mut f32, square: f32) {
    if square > *peak_square {
        *peak_square = square;
        *peak = math::sqrt(square);
    }
}

/// Feed it `(t, pose)` in time order; [`MotionMeter::stats`] gives the peaks so far.
/// Velocities are taken between consecutive samples, accelerations between
/// consecutive velocities. Samples that do not advance time, or whose pose is not
/// valid, are skipped.
#[derive(Clone, Copy, Debug, Default)]
pub struct MotionMeter {
    last: Option<(f32, Point3<f32>, UnitQuaternion<f32>)>,
    last_velocity: Option<(f32, Vector3<f32>, Vector3<f32>)>,
    stats: MotionStats,
    /// The squares of the peak speed and angular speed (see [`raise_root`]).
    peak_squares: [f32; 2],
}

impl MotionMeter {
    /// A meter that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one sample; the speeds since the previous one, unless it was skipped
    /// or is the first.
    pub fn push(&mut self, t: f32, pose: &Pose) -> Option<Speeds> {
        let Ok(rotation) = pose.try_rotation() else {
            return None;
        };
        if let Some((t0, ..)) = self.last {
            let dt = t - t0;
            if !(dt > 0.0) || !dt.is_finite() {
                return None;
            }
        }
        self.push_checked(t, &pose.point(), &rotation)
    }

    /// [`MotionMeter::push`] of a sample already checked (learning checks every
    /// sample before it measures them): `rotation` is the pose's
    /// [`Pose::try_rotation`], `t` after the previous sample's by a positive finite
    /// step.
    #[inline]
    pub(crate) fn push_checked(
        &mut self,
        t: f32,
        point: &Point3<f32>,
        rotation: &UnitQuaternion<f32>,
    ) -> Option<Speeds> {
        let mut speeds = None;
        if let Some((t0, p0, q0)) = self.last {
            let dt = t - t0;
            let v = (point - p0) / dt;
            let w = rotation_between(&q0, rotation) / dt;
            let t_mid = t0 + 0.5 * dt;
            let s = &mut self.stats;
            let [speed, angular] = &mut self.peak_squares;
            raise_root(&mut s.peak_speed, speed, v.norm_squared());
            raise_root(&mut s.peak_angular_speed, angular, w.norm_squared());
            if let Some((t_mid0, v0, w0)) = self.last_velocity {
                let dtm = t_mid - t_mid0;
                if dtm > 0.0 {
                    raise(&mut s.peak_acceleration, math::norm(&(v - v0)) / dtm);
                    raise(
                        &mut s.peak_angular_acceleration,
                        math::norm(&(w - w0)) / dtm,
                    );
                }
            }
            self.last_velocity = Some((t_mid, v, w));
            speeds = Some(Speeds {
                t: t_mid,
                linear: math::norm(&v),
                angular: math::norm(&w),
            });
        }
        self.last = Some((t, *point, *rotation));
        speeds
    }

    /// The peaks so far.
    pub fn stats(&self) -> MotionStats {
        self.stats
    }
}
