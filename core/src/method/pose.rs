//! Poses as plain data (`x,y,z` + unit quaternion `w,x,y,z`) and the small amount of
//! rigid-body math the method needs, on nalgebra's `f32` types.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::math;

/// How far a quaternion's norm may be from 1 before it is refused (inputs are
/// normalised internally, stored as given so that an unchanged scene reproduces the
/// stored bits).
pub const UNIT_TOLERANCE: f32 = 1e-3;

/// A pose in some parent frame: `position` in metres, `orientation` a unit
/// quaternion in scalar-first order `[w, x, y, z]`.
///
/// ```
/// use teachonce_core::Pose;
/// let tool2world = Pose { position: [0.3, 0.0, 0.45], orientation: [0.0, 1.0, 0.0, 0.0] };
/// assert!(tool2world.try_isometry().is_ok());
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Pose {
    /// `x, y, z` in metres.
    pub position: [f32; 3],
    /// Unit quaternion, `w, x, y, z`.
    pub orientation: [f32; 4],
}

/// Largest coordinate magnitude accepted, metres. Far beyond any arm's reach, and
/// small enough that no product or difference of two coordinates overflows `f32`.
pub const MAX_COORDINATE: f32 = 1e4;

/// Why a pose was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum PoseFault {
    /// A coordinate or quaternion component is NaN or infinite.
    NonFinite,
    /// A coordinate's magnitude exceeds [`MAX_COORDINATE`].
    OutOfRange,
    /// The quaternion is (near) zero or its norm is not within [`UNIT_TOLERANCE`] of 1.
    NotUnit,
}

impl Pose {
    /// The identity pose at the origin.
    pub const IDENTITY: Pose = Pose {
        position: [0.0; 3],
        orientation: [1.0, 0.0, 0.0, 0.0],
    };

    /// Checks the pose without converting it.
    pub fn check(&self) -> Result<(), PoseFault> {
        self.try_isometry().map(|_| ())
    }

    /// The pose as a rigid transform (child to parent), with the quaternion normalised.
    pub fn try_isometry(&self) -> Result<Isometry3<f32>, PoseFault> {
        let [x, y, z] = self.position;
        let rotation = self.try_rotation()?;
        // False for NaN and infinities too, which are told apart only then.
        if !self.position.iter().all(|c| c.abs() <= MAX_COORDINATE) {
            return Err(if self.position.iter().all(|c| c.is_finite()) {
                PoseFault::OutOfRange
            } else {
                PoseFault::NonFinite
            });
        }
        Ok(Isometry3::from_parts(Translation3::new(x, y, z), rotation))
    }

    /// The orientation as a normalised unit quaternion.
    pub fn try_rotation(&self) -> Result<UnitQuaternion<f32>, PoseFault> {
        let (norm, unit) = normalise(&self.orientation);
        // A NaN or infinite component makes the norm NaN or infinite, which fails
        // this test too: non-finite components are looked for only then.
        if !((norm - 1.0).abs() <= UNIT_TOLERANCE) {
            return Err(if self.orientation.iter().all(|c| c.is_finite()) {
                PoseFault::NotUnit
            } else {
                PoseFault::NonFinite
            });
        }
        Ok(UnitQuaternion::new_unchecked(unit))
    }

    /// The position as a point.
    pub fn point(&self) -> Point3<f32> {
        let [x, y, z] = self.position;
        Point3::new(x, y, z)
    }

    /// Builds a pose from nalgebra parts.
    pub fn from_parts(position: &Point3<f32>, orientation: &UnitQuaternion<f32>) -> Pose {
        Pose {
            position: [position.x, position.y, position.z],
            orientation: [orientation.w, orientation.i, orientation.j, orientation.k],
        }
    }

    /// Builds a pose from a rigid transform.
    pub fn from_isometry(iso: &Isometry3<f32>) -> Pose {
        Pose::from_parts(&Point3::from(iso.translation.vector), &iso.rotation)
    }

    /// True when both poses hold the same bits (used for the exact identity of an
    /// unchanged frame: `0.0` and `-0.0` count as different, which only costs a
    /// recomputation, never a wrong result).
    pub fn bits_eq(&self, other: &Pose) -> bool {
        self.position
            .iter()
            .chain(self.orientation.iter())
            .zip(other.position.iter().chain(other.orientation.iter()))
            .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

/// The quaternion `w, x, y, z` divided by its norm, and the norm: `new_normalize`
/// without its second square root, the same bits (the quantiser relies on it being
/// [`Pose::try_rotation`]'s).
pub(crate) fn normalise(orientation: &[f32; 4]) -> (f32, Quaternion<f32>) {
    let [w, x, y, z] = *orientation;
    let q = Quaternion::new(w, x, y, z);
    let norm = math::norm(&q.coords);
    (norm, q / norm)
}

/// Largest rotation angle between two orientations (radians) that [`slerp_short`]
/// interpolates linearly (normalised: nlerp) instead of spherically. nlerp's
/// rotation angle differs from slerp's by at most `(sqrt 3 / 432) theta^3`
/// (`0.00401 theta^3`, at `t = 1/2 -+ 1/(2 sqrt 3)`) for an angle `theta` between
/// the ends, so by at most [`NLERP_ANGLE_ERROR`] here; neighbouring samples of a
/// demonstration (0.05 rad at 100 Hz is 5 rad/s) take this path.
pub const NLERP_MAX_ANGLE: f32 = 0.05;
/// The bound on nlerp's angle error below [`NLERP_MAX_ANGLE`], radians
/// (`0.00401 * 0.05^3`), before `f32` rounding.
pub const NLERP_ANGLE_ERROR: f32 = 5.02e-7;
/// `cos(NLERP_MAX_ANGLE / 2)` rounded down (0.0500013 rad): the dot product of
/// two unit quaternions is the cosine of half the rotation angle between them.
const NLERP_MIN_DOT: f32 = 0.999_687_5;

/// Spherical interpolation on the shorter arc; `t = 0` gives `a`, `t = 1` gives `b`.
/// Never panics. The angle is taken as `2 atan2(|b - a|, |b + a|)`, which stays
/// accurate for nearby quaternions (an `acos` of the dot product, as nalgebra's
/// `slerp` uses, loses up to ~4e-4 rad in `f32` there); inputs at most
/// [`NLERP_MAX_ANGLE`] apart are interpolated linearly and normalised (no
/// trigonometry; within [`NLERP_ANGLE_ERROR`] of slerp).
pub fn slerp_short(
    a: &UnitQuaternion<f32>,
    b: &UnitQuaternion<f32>,
    t: f32,
) -> UnitQuaternion<f32> {
    let qa = a.coords;
    // q and -q are the same rotation: take the one on a's side.
    let qb = if qa.dot(&b.coords) < 0.0 {
        -b.coords
    } else {
        b.coords
    };
    let mixed = if qa.dot(&qb) >= NLERP_MIN_DOT {
        qa + (qb - qa) * t
    } else {
        let angle = arc(&qa, &qb);
        let s = sin_quarter(angle);
        qa * (sin_quarter((1.0 - t) * angle) / s) + qb * (sin_quarter(t * angle) / s)
    };
    // |qa + qb| >= sqrt(2) after the flip, so `mixed` is far from zero.
    math::unit_quaternion(&Quaternion::from(mixed))
}

/// Angle between two unit quaternions as 4-vectors (`b` already on `a`'s side),
/// in `[0, pi/2]`: half the rotation angle between them. `2 atan2(|b - a|, |b + a|)`
/// stays accurate for nearby quaternions, where `acos` of the dot product does not.
fn arc(a: &nalgebra::Vector4<f32>, b: &nalgebra::Vector4<f32>) -> f32 {
    2.0 * math::atan2(math::norm(&(b - a)), math::norm(&(b + a)))
}

/// Rotation angle (radians, `[0, pi]`) between two orientations, `q` and `-q` the
/// same; accurate for small angles (see [`slerp_short`]).
pub(crate) fn angle_between(a: &UnitQuaternion<f32>, b: &UnitQuaternion<f32>) -> f32 {
    let (qa, qb) = (a.coords, b.coords);
    let qb = if qa.dot(&qb) < 0.0 { -qb } else { qb };
    2.0 * arc(&qa, &qb)
}

/// `sin x` for `x` in `[0, pi/2]` (all that slerp needs; clamped there), an odd
/// Taylor polynomial to `x^11`: truncation error below 6e-8 on the range. `libm::sinf`
/// evaluates its kernel in `f64`, which a single-precision FPU (Cortex-M4F) emulates in
/// software, about 1,000 instructions a call against about 15 here.
fn sin_quarter(x: f32) -> f32 {
    let x = x.clamp(0.0, core::f32::consts::FRAC_PI_2);
    let x2 = x * x;
    let tail = -1.0 / 5040.0 + x2 * (1.0 / 362_880.0 + x2 * (-1.0 / 39_916_800.0));
    x * (1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * tail)))
}

/// Linear interpolation of points; `t = 0` gives `a` exactly.
pub fn lerp_point(a: &Point3<f32>, b: &Point3<f32>, t: f32) -> Point3<f32> {
    a + (b - a) * t
}

/// Interpolates two poses (positions linearly, orientations by [`slerp_short`]).
/// `t == 0` and `t == 1` return the end poses' bits exactly.
pub fn interpolate(a: &Pose, b: &Pose, t: f32) -> Pose {
    interpolate_rotated(a, b, t, || (a.try_rotation(), b.try_rotation()))
}

/// [`interpolate`] with the poses' orientations given by `rotations` (their
/// [`Pose::try_rotation`]s, asked for only when the poses are mixed): for a caller
/// that interpolates the same two poses many times and converts them once.
pub(crate) fn interpolate_rotated(
    a: &Pose,
    b: &Pose,
    t: f32,
    rotations: impl FnOnce() -> (
        Result<UnitQuaternion<f32>, PoseFault>,
        Result<UnitQuaternion<f32>, PoseFault>,
    ),
) -> Pose {
    if t <= 0.0 || a.bits_eq(b) {
        return *a;
    }
    if t >= 1.0 {
        return *b;
    }
    match rotations() {
        (Ok(qa), Ok(qb)) => Pose::from_parts(
            &lerp_point(&a.point(), &b.point(), t),
            &slerp_short(&qa, &qb, t),
        ),
        // Stored and computed poses are checked before they get here; keep the
        // nearer end rather than produce a NaN.
        _ => {
            if t < 0.5 {
                *a
            } else {
                *b
            }
        }
    }
}

/// The world-frame rotation vector (axis times angle, radians) that turns `a` into `b`.
pub fn rotation_between(a: &UnitQuaternion<f32>, b: &UnitQuaternion<f32>) -> Vector3<f32> {
    let delta = (b * a.inverse()).into_inner();
    // Shorter way round: q and -q are the same rotation.
    let delta = if delta.w < 0.0 { -delta } else { delta };
    // nalgebra's `scaled_axis` (axis times `2 atan2(|v|, |w|)`) with the core's
    // square root and arc tangent.
    let imag = delta.imag();
    let sine = math::norm(&imag);
    if !(sine > 0.0) {
        return Vector3::zeros();
    }
    imag / sine * (math::atan2(sine, delta.w.abs()) * 2.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// nlerp where slerp_short takes it: within the stated bound of an exact (f64)
    /// slerp, plus the rounding of an `f32` unit quaternion (2.5e-7 rad).
    #[test]
    fn nlerp_is_within_its_bound_of_slerp() {
        extern crate std;
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut uniform = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut worst: f64 = 0.0;
        for _ in 0..20_000 {
            let axis = [uniform() - 0.5, uniform() - 0.5, uniform() - 0.5];
            let (axis_b, theta, t) = (
                [uniform() - 0.5, uniform() - 0.5, uniform() - 0.5],
                f64::from(NLERP_MAX_ANGLE) * uniform(),
                uniform(),
            );
            let rotation = |axis: [f64; 3], angle: f64| {
                let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
                let (s, c) = (0.5 * angle).sin_cos();
                [c, s * axis[0] / n, s * axis[1] / n, s * axis[2] / n]
            };
            let product = |p: [f64; 4], q: [f64; 4]| {
                [
                    p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
                    p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
                    p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
                    p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0],
                ]
            };
            let a = rotation(axis, 6.0 * uniform());
            let b = product(rotation(axis_b, theta), a);
            let exact = product(rotation(axis_b, t * theta), a);
            let unit = |q: [f64; 4]| {
                UnitQuaternion::new_normalize(Quaternion::new(
                    q[0] as f32,
                    q[1] as f32,
                    q[2] as f32,
                    q[3] as f32,
                ))
            };
            let got = slerp_short(&unit(a), &unit(b), t as f32);
            let got = [got.w, got.i, got.j, got.k].map(f64::from);
            let norm = got.iter().map(|c| c * c).sum::<f64>().sqrt();
            let dot = got.iter().zip(exact).map(|(g, e)| g * e).sum::<f64>() / norm;
            worst = worst.max(2.0 * dot.abs().min(1.0).acos());
        }
        let bound = f64::from(NLERP_ANGLE_ERROR) + 2.5e-7;
        assert!(
            worst <= bound,
            "worst angle error {worst:e} rad, bound {bound:e}"
        );
    }

    /// The fault of a pose is the first of, in order: a non-finite orientation
    /// component, a quaternion not of unit norm, a non-finite coordinate, a
    /// coordinate beyond `MAX_COORDINATE`; over every placement of special values.
    #[test]
    fn pose_faults_come_in_their_order() {
        let specials = [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e20,
            -2e4,
            MAX_COORDINATE,
            0.5,
        ];
        let unit = [0.5f32, 0.5, -0.5, 0.5];
        let mut checked = 0;
        for (i, a) in specials.iter().enumerate() {
            for b in &specials[i..] {
                for (slot_a, slot_b) in (0..7).flat_map(|x| (0..7).map(move |y| (x, y))) {
                    let mut c = [0.1f32, -0.2, 0.3, unit[0], unit[1], unit[2], unit[3]];
                    c[slot_a] = *a;
                    c[slot_b] = *b;
                    let pose = Pose {
                        position: [c[0], c[1], c[2]],
                        orientation: [c[3], c[4], c[5], c[6]],
                    };
                    let (q, p) = (&c[3..], &c[..3]);
                    let norm = q.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
                    let rotation = if !q.iter().all(|v| v.is_finite()) {
                        Err(PoseFault::NonFinite)
                    } else if !((norm - 1.0).abs() <= f64::from(UNIT_TOLERANCE)) {
                        Err(PoseFault::NotUnit)
                    } else {
                        Ok(())
                    };
                    let pose_fault = rotation.and_then(|()| {
                        if !p.iter().all(|v| v.is_finite()) {
                            Err(PoseFault::NonFinite)
                        } else if !p.iter().all(|v| v.abs() <= MAX_COORDINATE) {
                            Err(PoseFault::OutOfRange)
                        } else {
                            Ok(())
                        }
                    });
                    assert_eq!(pose.try_rotation().map(|_| ()), rotation, "{pose:?}");
                    assert_eq!(pose.check(), pose_fault, "{pose:?}");
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 28 * 49);
    }

    #[test]
    fn sin_quarter_matches_f64_sine() {
        extern crate std;
        let mut worst: f64 = 0.0;
        for k in 0..=100_000 {
            let x = k as f32 * core::f32::consts::FRAC_PI_2 / 100_000.0;
            let err = (f64::from(sin_quarter(x)) - f64::from(x).sin()).abs();
            worst = worst.max(err);
        }
        assert!(worst < 2e-7, "worst error {worst}");
        assert_eq!(sin_quarter(0.0), 0.0);
    }
}
