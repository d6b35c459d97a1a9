//! Serial-chain kinematics of an arm: forward kinematics, the geometric Jacobian
//! and inverse kinematics by damped least squares, in `f64`.
//!
//! A chain is what URDF describes: per revolute joint a fixed `joint2parent`
//! transform (its origin) and an axis in the joint frame; after the last joint the
//! fixed `tool2flange` transform. Modified (Craig) and standard DH tables convert
//! into it ([`Chain::from_modified_dh`], [`Chain::from_standard_dh`]).

use nalgebra::{DMatrix, DVector, Isometry3, Translation3, Unit, UnitQuaternion, Vector3, Vector6};

/// One revolute joint: the fixed transform from its parent link, then a rotation by
/// `q` about `axis` (unit, in the joint's frame).
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// The joint's name (URDF) or `joint{i}`.
    pub name: String,
    /// `joint2parent` at `q = 0`.
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
}

/// A serial chain from the robot base (the world frame of the scenes) to the tool.
#[derive(Clone, Debug, PartialEq)]
pub struct Chain {
    /// The joints, base first.
    pub joints: Vec<Joint>,
    /// `tool2flange`: from the last joint's frame to the tool centre point.
    pub tool: Isometry3<f64>,
}

/// How inverse kinematics went for one pose.
#[derive(Clone, Debug, PartialEq)]
pub struct IkSolution {
    /// The joint angles, rad.
    pub q: DVector<f64>,
    /// Position error of the solution's forward kinematics, m.
    pub position_error: f64,
    /// Orientation error, rad.
    pub orientation_error: f64,
    /// Smallest singular value of the Jacobian at the solution (0: singular).
    pub sigma_min: f64,
}

/// Position and orientation errors below which IK stops (m, rad).
pub const IK_TOLERANCE: (f64, f64) = (1e-9, 1e-9);

impl Chain {
    /// A chain from a modified DH table: rows `(alpha_(i-1), d_i, a_(i-1))` (Craig:
    /// `Rot_x(alpha) Trans_x(a) Rot_z(q) Trans_z(d)`), then `flange2last` along the
    /// last z by `flange_d`, then `tool2flange`.
    pub fn from_modified_dh(rows: &[(f64, f64, f64)], flange_d: f64, tool: Isometry3<f64>) -> Self {
        let joints = rows
            .iter()
            .enumerate()
            .map(|(i, &(alpha, d, a))| Joint {
                name: format!("joint{}", i + 1),
                origin: Isometry3::from_parts(
                    Translation3::new(a, 0.0, 0.0),
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha),
                ) * Translation3::new(0.0, 0.0, d),
                axis: Vector3::z_axis(),
            })
            .collect();
        Chain {
            joints,
            tool: Isometry3::from(Translation3::new(0.0, 0.0, flange_d)) * tool,
        }
    }

    /// A chain from a standard DH table: rows `(d_i, a_i, alpha_i)`
    /// (`Rot_z(q) Trans_z(d) Trans_x(a) Rot_x(alpha)`), then `tool2flange`.
    pub fn from_standard_dh(rows: &[(f64, f64, f64)], tool: Isometry3<f64>) -> Self {
        let fixed = |&(d, a, alpha): &(f64, f64, f64)| {
            Isometry3::from(Translation3::new(0.0, 0.0, d))
                * Isometry3::from_parts(
                    Translation3::new(a, 0.0, 0.0),
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha),
                )
        };
        let mut origin = Isometry3::identity();
        let mut joints = Vec::new();
        for (i, row) in rows.iter().enumerate() {
            joints.push(Joint {
                name: format!("joint{}", i + 1),
                origin,
                axis: Vector3::z_axis(),
            });
            origin = fixed(row);
        }
        Chain {
            joints,
            tool: origin * tool,
        }
    }

    /// Degrees of freedom.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// `tool2world` at `q`.
    pub fn forward(&self, q: &[f64]) -> Isometry3<f64> {
        let mut pose = Isometry3::identity();
        for (joint, &angle) in self.joints.iter().zip(q) {
            pose = pose * joint.origin * UnitQuaternion::from_axis_angle(&joint.axis, angle);
        }
        pose * self.tool
    }

    /// `tool2world` and the geometric Jacobian (rows: linear velocity of the tool
    /// centre, then angular velocity, both in the world frame).
    pub fn jacobian(&self, q: &[f64]) -> (Isometry3<f64>, DMatrix<f64>) {
        let n = self.dof();
        let mut axes = Vec::with_capacity(n);
        let mut pose = Isometry3::identity();
        for (joint, &angle) in self.joints.iter().zip(q) {
            pose *= joint.origin;
            axes.push((
                pose.translation.vector,
                pose.rotation * joint.axis.into_inner(),
            ));
            pose *= UnitQuaternion::from_axis_angle(&joint.axis, angle);
        }
        let tool = pose * self.tool;
        let p = tool.translation.vector;
        let mut jac = DMatrix::zeros(6, n);
        for (i, (origin, axis)) in axes.iter().enumerate() {
            let linear = axis.cross(&(p - origin));
            for r in 0..3 {
                jac[(r, i)] = linear[r];
                jac[(r + 3, i)] = axis[r];
            }
        }
        (tool, jac)
    }

    /// Inverse kinematics for `target` from the seed `q0`: first one step of
    /// `null_gain * (rest - q0)` in the Jacobian's null space (a redundant arm's
    /// posture drifts toward `rest`, smoothly from one setpoint to the next), then
    /// Gauss-Newton steps on the pose error with the pseudo-inverse (damped only
    /// near a singularity), at most `iterations`. The result says how close it came.
    pub fn inverse(
        &self,
        target: &Isometry3<f64>,
        q0: &DVector<f64>,
        rest: &DVector<f64>,
        null_gain: f64,
        iterations: usize,
    ) -> IkSolution {
        let n = self.dof();
        let mut q = q0.clone();
        let (_, seed_jac) = self.jacobian(q.as_slice());
        // Damping only where the arm is close to singular, judged at
        // the seed: the steps from it are small (one SVD a solve, not one a step).
        let sigma = smallest_singular_value(&seed_jac);
        let lambda = if sigma < SINGULAR_SIGMA {
            (SINGULAR_SIGMA - sigma) * 0.5
        } else {
            0.0
        };
        let pinv = |jac: &DMatrix<f64>| {
            let jt = jac.transpose();
            let m = jac * &jt + DMatrix::identity(6, 6) * (lambda * lambda + 1e-14);
            m.try_inverse().map(|inv| jt * inv)
        };
        if n > 6 && null_gain > 0.0 {
            if let Some(p) = pinv(&seed_jac) {
                let null = DMatrix::identity(n, n) - p * &seed_jac;
                q += null * ((rest - &q) * null_gain);
            }
        }
        let (mut pose, mut jac) = self.jacobian(q.as_slice());
        let mut error = pose_error(target, &pose);
        for _ in 0..iterations {
            if error.fixed_rows::<3>(0).norm() < IK_TOLERANCE.0
                && error.fixed_rows::<3>(3).norm() < IK_TOLERANCE.1
            {
                break;
            }
            let Some(p) = pinv(&jac) else {
                break;
            };
            q += p * DVector::from_column_slice(error.as_slice());
            (pose, jac) = self.jacobian(q.as_slice());
            error = pose_error(target, &pose);
        }
        IkSolution {
            sigma_min: smallest_singular_value(&jac),
            q,
            position_error: error.fixed_rows::<3>(0).norm(),
            orientation_error: error.fixed_rows::<3>(3).norm(),
        }
    }
}

/// Below this smallest singular value of the Jacobian the arm counts as at a
/// singularity: the inverse kinematics is damped, and joint rates there grow
/// without bound as the tool passes (no slowing keeps them).
pub const SINGULAR_SIGMA: f64 = 0.02;

/// The smallest singular value of a Jacobian (its distance to a singularity).
pub fn smallest_singular_value(jac: &DMatrix<f64>) -> f64 {
    jac.clone()
        .svd(false, false)
        .singular_values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

/// The error from `current` to `target`: position difference, then the rotation
/// vector of `target * current^-1` (world frame).
pub fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panda() -> Chain {
        crate::robot::profile("panda").unwrap().chain()
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let chain = panda();
        let q = [0.1, -0.5, 0.2, -2.0, 0.3, 1.6, 0.7];
        let (pose, jac) = chain.jacobian(&q);
        for i in 0..7 {
            let mut dq = q;
            dq[i] += 1e-7;
            let moved = chain.forward(&dq);
            let e = pose_error(&moved, &pose) / 1e-7;
            for r in 0..6 {
                assert!((e[r] - jac[(r, i)]).abs() < 1e-5, "joint {i} row {r}");
            }
        }
    }

    #[test]
    fn ik_finds_a_reachable_pose_from_a_nearby_seed() {
        let chain = panda();
        let q = DVector::from_vec(vec![0.1, -0.5, 0.2, -2.0, 0.3, 1.6, 0.7]);
        let target = chain.forward(q.as_slice());
        let seed = q.map(|v| v + 0.05);
        let solution = chain.inverse(&target, &seed, &q, 0.0, 100);
        assert!(solution.position_error < 1e-9, "{solution:?}");
        assert!(solution.orientation_error < 1e-9, "{solution:?}");
    }
}
