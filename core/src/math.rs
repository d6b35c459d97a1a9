//! Every square root and arc tangent of the core's own code goes through here, so
//! that a target with a hardware square root uses it: on Arm with the hard-float ABI
//! (an FPU, e.g. the Cortex-M4F) one `vsqrt.f32`, elsewhere `libm::sqrtf` (software on 32-bit Arm
//! without an FPU, on RISC-V without F). Both are the correctly rounded IEEE-754
//! square root, so the results are the same bits on every target (the QEMU run of
//! `tests/perf/qemu_m4.sh` checks it against x86-64).
//!
//! The crate-internal `norm` and `normalize` are nalgebra's `norm` and `normalize`
//! with this square root: the same arithmetic in the same order, so the same bits.

use nalgebra::{Quaternion, SVector, Unit, UnitQuaternion, Vector3};

/// The correctly rounded square root of `x` (NaN below zero, `-0.0` for `-0.0`).
#[inline(always)]
pub fn sqrt(x: f32) -> f32 {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    {
        hardware_sqrt(x)
    }
    #[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
    {
        libm::sqrtf(x)
    }
}

/// `vsqrt.f32` on an Arm FPU. Stable Rust has no safe square root in `core`
/// (`f32::sqrt` is `std` only), so this is the crate's one `unsafe` block. The
/// cfg is the hard-float ABI: Arm's FPU target features cannot be tested by `cfg`
/// on stable, and an `eabihf` target has single-precision VFP registers by
/// definition. The value goes through a core register and `s0` is saved and
/// restored inside the block, because the `sreg` register class needs the `vfp2`
/// feature, which single-precision-only FPUs (`vfp4d16sp`) do not report.
#[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
#[allow(unsafe_code)]
#[inline(always)]
fn hardware_sqrt(x: f32) -> f32 {
    let mut bits = x.to_bits();
    // SAFETY: the block reads and writes only the two core registers it declares
    // and `s0`, which it restores before it ends; it touches no memory and no
    // stack. It is not `preserves_flags`: vsqrt may set FPSCR's cumulative
    // exception bits (invalid for a negative input, inexact), which Rust counts
    // among the flags.
    unsafe {
        core::arch::asm!(
            "vmov {saved}, s0",
            "vmov s0, {bits}",
            "vsqrt.f32 s0, s0",
            "vmov {bits}, s0",
            "vmov s0, {saved}",
            bits = inout(reg) bits,
            saved = out(reg) _,
            options(pure, nomem, nostack),
        );
    }
    f32::from_bits(bits)
}

/// `atan2(y, x)`, radians: libm's on every target (nalgebra's own arc tangent is
/// the platform's with `std`, libm's without: not the same bits on host and device).
#[inline]
pub(crate) fn atan2(y: f32, x: f32) -> f32 {
    libm::atan2f(y, x)
}

/// The turn about the unit axis `up` by the angle of the direction `(x, y)` (from
/// `x` toward `y`), as `UnitQuaternion::from_axis_angle(up, atan2(y, x))` but
/// without trigonometry (libm's `sinf`/`cosf` reduce in software `f64` on a
/// single-precision FPU): from the half angle, `(r + x, y up) / |.|` with
/// `r = |(x, y)|`, or the same turn as `(|y|, sign(y) (r - x) up) / |.|` for `x < 0`,
/// where `r + x` would cancel (`(r - x)(r + x) = y^2`). The scalar part is never
/// negative, as `from_axis_angle`'s for angles in `[-pi, pi]`. The identity for
/// `(0, 0)`, as `atan2(0, 0) = 0`. Within 1e-6 rad of the trigonometric form (its
/// test: 4.1e-7 at worst over every direction and axis tried).
pub(crate) fn turn_toward(up: &Unit<Vector3<f32>>, x: f32, y: f32) -> UnitQuaternion<f32> {
    let r = sqrt(x * x + y * y);
    if r == 0.0 {
        return UnitQuaternion::identity();
    }
    let (w, u) = if x >= 0.0 {
        (r + x, y)
    } else if y < 0.0 {
        (-y, x - r)
    } else {
        (y, r - x)
    };
    let axis = up.into_inner() * u;
    unit_quaternion(&Quaternion::new(w, axis.x, axis.y, axis.z))
}

/// `f32::max` (the other value where one is NaN), inline: on a target without a
/// maximum instruction (the Cortex-M4F has none) `f32::max` is a call to
/// compiler-builtins' `fmaxf`, this is a compare and a select with its result.
#[inline]
pub(crate) fn max(a: f32, b: f32) -> f32 {
    if a.is_nan() || a < b {
        b
    } else {
        a
    }
}

/// `f32::min` (the other value where one is NaN), inline, as [`max`].
#[inline]
pub(crate) fn min(a: f32, b: f32) -> f32 {
    if a.is_nan() || b < a {
        b
    } else {
        a
    }
}

/// `x.is_finite() && x >= 0.0` from the bits: below infinity's with the sign clear,
/// or `-0.0`. LLVM may turn the two comparisons into a floating-point class test,
/// which it lowers for the Cortex-M4F into some 20 integer instructions (it did so
/// in learning's nearest-frame search).
#[inline]
pub(crate) fn is_finite_non_negative(x: f32) -> bool {
    let bits = x.to_bits();
    bits < f32::INFINITY.to_bits() || bits == (-0.0f32).to_bits()
}

/// `x.is_finite() && x > 0.0` from the bits (see [`is_finite_non_negative`]): above
/// `+0.0`'s and below infinity's, which leaves out the sign bit, NaN and `-0.0`.
#[inline]
pub(crate) fn is_finite_positive(x: f32) -> bool {
    x.to_bits().wrapping_sub(1) < f32::INFINITY.to_bits() - 1
}

/// Euclidean norm of a vector: nalgebra's `v.norm()`, bit for bit.
#[inline]
pub(crate) fn norm<const D: usize>(v: &SVector<f32, D>) -> f32 {
    sqrt(v.norm_squared())
}

/// `v / |v|`: nalgebra's `v.normalize()`, bit for bit (NaN for a zero vector).
#[inline]
pub(crate) fn normalize<const D: usize>(v: &SVector<f32, D>) -> SVector<f32, D> {
    v / norm(v)
}

/// `q / |q|` as a unit quaternion: nalgebra's `UnitQuaternion::new_normalize`, bit
/// for bit.
#[inline]
pub(crate) fn unit_quaternion(q: &Quaternion<f32>) -> UnitQuaternion<f32> {
    UnitQuaternion::new_unchecked(Quaternion::from(normalize(&q.coords)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_is_f32_max() {
        let values = [
            0.0,
            1.0,
            -1.0,
            3.5e-3,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ];
        for a in values {
            for b in values {
                let (ours, std) = (max(a, b), a.max(b));
                assert!(ours.to_bits() == std.to_bits() || (ours.is_nan() && std.is_nan()));
            }
        }
    }

    #[test]
    fn bit_tests_are_the_two_float_tests() {
        let mut state = 0x9e37_79b9u32;
        let specials = [
            0.0f32,
            -0.0,
            f32::MIN_POSITIVE,
            f32::MAX,
            f32::INFINITY,
            f32::NAN,
        ];
        let values = specials
            .into_iter()
            .chain(specials.map(|v| -v))
            .chain((0..100_000).map(|_| {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                f32::from_bits(state)
            }));
        for x in values {
            assert_eq!(
                is_finite_non_negative(x),
                x.is_finite() && x >= 0.0,
                "{x:e} ({:08x})",
                x.to_bits()
            );
            assert_eq!(
                is_finite_positive(x),
                x.is_finite() && x > 0.0,
                "{x:e} ({:08x})",
                x.to_bits()
            );
        }
    }

    #[test]
    fn turn_toward_is_the_trigonometric_turn_within_its_bound() {
        let axes = [
            Vector3::z(),
            Vector3::new(0.3f32, -0.2, 0.93),
            Vector3::new(-0.7f32, 0.7, 0.1),
        ];
        // The bound stated on `turn_toward` (both forms round).
        const BOUND: f32 = 1e-6;
        let mut worst: f32 = 0.0;
        for axis in axes {
            let up = Unit::new_normalize(axis);
            // Every direction on a fine circle, the half turn's neighbourhood densely
            // (where the half angle's scalar part cancels), two lengths.
            let near_half_turn = (0..2000).map(|k| core::f32::consts::PI - 1e-6 * k as f32);
            let circle = (0..20_000).map(|k| -3.2 + 6.4 * k as f32 / 20_000.0);
            for angle in circle
                .chain(near_half_turn.clone())
                .chain(near_half_turn.map(|a| -a))
            {
                for length in [1.0f32, 3.7e-3] {
                    let (x, y) = (length * libm::cosf(angle), length * libm::sinf(angle));
                    let ours = turn_toward(&up, x, y);
                    let trig = UnitQuaternion::from_axis_angle(&up, libm::atan2f(y, x));
                    assert!(ours.w >= 0.0, "scalar part of {angle}");
                    worst = worst.max(crate::method::pose::angle_between(&ours, &trig));
                }
            }
        }
        assert!(worst <= BOUND, "{worst}");
        assert_eq!(
            turn_toward(&Unit::new_normalize(Vector3::z()), 0.0, 0.0),
            UnitQuaternion::identity()
        );
    }

    #[test]
    fn norm_and_normalize_are_nalgebras() {
        let v = nalgebra::Vector4::new(0.3f32, -1.7, 2.9e-3, 4.1);
        assert_eq!(norm(&v).to_bits(), v.norm().to_bits());
        assert_eq!(normalize(&v), v.normalize());
        let q = Quaternion::new(0.9f32, 0.1, -0.2, 0.3);
        assert_eq!(unit_quaternion(&q), UnitQuaternion::new_normalize(q));
    }
}
