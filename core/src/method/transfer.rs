//! Transfer frames (paper III-B): origin on the hull of the preceding frame, `x`
//! along the line between the two frame origins, `z` as close to up as possible.

use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

use crate::math;

/// Below this |x ⨯ up| (about 0.06 degrees) the x axis counts as vertical and the
/// frame takes its `z` from the preceding frame's orientation instead of from up.
const VERTICAL_SINE: f32 = 1e-3;
/// Transfers shorter than this (metres) in the demonstration are not stretched.
pub const MIN_STRETCH_LENGTH: f32 = 1e-4;

/// A transfer frame `V`: `transfer2world` plus the length `L` of its (not normalised)
/// x axis `p_cut,s - p_cut,p`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TransferFrame {
    /// `p_cut,p`, the origin.
    pub origin: Point3<f32>,
    /// Axes of the frame in the world: `x` toward `to`, `z` up-most, right-handed.
    pub rotation: UnitQuaternion<f32>,
    /// `L = |O_s - O_p| - d_max,p - d_max,s`; negative when the hulls overlap.
    pub length: f32,
}

/// Builds the transfer frame from `from` (origin `O_p`, hull radius `d_from`) to
/// `to` (`O_s`, `d_to`). `from_orientation` (the preceding frame's orientation)
/// decides `z` when `x` is vertical, so that the result still turns with the scene.
/// `None` when the origins coincide (no direction); never NaN otherwise.
///
/// ```
/// use nalgebra::{Point3, UnitQuaternion, Vector3};
/// use teachonce_core::transfer_frame;
/// let v = transfer_frame(&Point3::new(0.0, 0.0, 0.0), 0.1, &Point3::new(1.0, 0.0, 0.0), 0.1,
///                        &Vector3::z(), &UnitQuaternion::identity()).unwrap();
/// assert!((v.length - 0.8).abs() < 1e-6);
/// assert!((v.origin.x - 0.1).abs() < 1e-6);
/// assert!((v.rotation * Vector3::z() - Vector3::z()).norm() < 1e-6);
/// ```
pub fn transfer_frame(
    from: &Point3<f32>,
    d_from: f32,
    to: &Point3<f32>,
    d_to: f32,
    up: &Vector3<f32>,
    from_orientation: &UnitQuaternion<f32>,
) -> Option<TransferFrame> {
    let line = to - from;
    // Scale before normalising: |line|^2 underflows f32 below ~1e-19 m (a subnormal
    // norm is too coarse to give a unit x, and the frame's quaternion came out
    // non-unit) and overflows above ~1e19 m (reported as coincident frames).
    let scale = line.amax();
    if !(scale > 0.0) || !scale.is_finite() {
        return None;
    }
    let scaled = line / scale;
    let scaled_norm = math::norm(&scaled);
    let distance = scale * scaled_norm;
    if !distance.is_finite() {
        return None;
    }
    let x = scaled / scaled_norm;
    let z = [
        *up,
        from_orientation * Vector3::x(),
        from_orientation * Vector3::y(),
    ]
    .iter()
    .filter_map(|reference| {
        let reference = reference.try_normalize(0.0)?;
        let z = reference - x * x.dot(&reference);
        let norm = math::norm(&z);
        // A second Gram-Schmidt pass: near the vertical threshold the first leaves
        // z off orthogonal by up to ~1e-4.
        (norm > VERTICAL_SINE).then(|| {
            let z = z / norm;
            let z = z - x * x.dot(&z);
            z / math::norm(&z)
        })
    })
    .next()?;
    let y = z.cross(&x);
    // Normalised again so that the frame stays unit whatever rounding left in the matrix.
    let rotation = UnitQuaternion::new_normalize(
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[x, y, z]),
        ))
        .into_inner(),
    );
    Some(TransferFrame {
        origin: from + x * d_from,
        rotation,
        length: distance - d_from - d_to,
    })
}
