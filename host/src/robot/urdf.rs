//! An arm from a URDF file (`check --urdf FILE --base-link L --tool-link L`): the
//! serial chain of joints from the base link to the tool link, read with `urdf-rs`.
//! Fixed joints fold into the next joint's origin (or the tool); revolute and
//! continuous joints are the chain's joints; any other joint type on the chain is
//! refused. Limits: URDF's `lower`, `upper`, `velocity`, and URDF 1.1's
//! `acceleration` and `jerk` where given (else not checked).

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use super::kinematics::{Chain, Joint};
use super::{Arm, JointLimits};
use crate::error::{CliError, CliResult};

fn origin(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [roll, pitch, yaw] = pose.rpy.0;
    // URDF's rpy: fixed axes x, then y, then z (R = Rz Ry Rx), as nalgebra's.
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

/// The arm from `base` to `tool` in the URDF at `path`.
pub fn read(path: &Path, base: &str, tool: &str) -> CliResult<Arm> {
    let place = path.display();
    let robot = urdf_rs::read_file(path).map_err(|e| {
        CliError(format!(
            "{place}: not a URDF file ({e}); fix: give a URDF (xacro files must be expanded first: xacro FILE > FILE.urdf)"
        ))
    })?;
    let links: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
    for (flag, name) in [("--base-link", base), ("--tool-link", tool)] {
        if !links.contains(&name) {
            return Err(CliError(format!(
                "{place}: no link `{name}` ({flag}); fix: one of: {}",
                links.join(", ")
            )));
        }
    }
    let by_child: HashMap<&str, &urdf_rs::Joint> = robot
        .joints
        .iter()
        .map(|j| (j.child.link.as_str(), j))
        .collect();
    // From the tool up to the base.
    let mut path_joints = Vec::new();
    let mut link = tool;
    while link != base {
        let Some(joint) = by_child.get(link) else {
            return Err(CliError(format!(
                "{place}: link `{tool}` does not hang below `{base}` (reached `{link}`, which no joint moves); fix: give a --base-link above --tool-link"
            )));
        };
        path_joints.push(*joint);
        link = joint.parent.link.as_str();
    }
    path_joints.reverse();
    let mut joints = Vec::new();
    let mut limits = Vec::new();
    let mut fixed = Isometry3::identity();
    for j in path_joints {
        let at = fixed * origin(&j.origin);
        match j.joint_type {
            urdf_rs::JointType::Fixed => fixed = at,
            urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                let axis = Vector3::from(j.axis.xyz.0);
                let Some(axis) = Unit::try_new(axis, 1e-9) else {
                    return Err(CliError(format!(
                        "{place}: joint `{}` has a zero axis; fix: give <axis xyz=\"0 0 1\"/>",
                        j.name
                    )));
                };
                let continuous = j.joint_type == urdf_rs::JointType::Continuous;
                let l = &j.limit;
                let positive = |v: f64| if v > 0.0 { v } else { f64::INFINITY };
                limits.push(JointLimits {
                    lower: if continuous { f64::NEG_INFINITY } else { l.lower },
                    upper: if continuous { f64::INFINITY } else { l.upper },
                    velocity: positive(l.velocity),
                    acceleration: positive(l.acceleration),
                    jerk: positive(l.jerk),
                });
                joints.push(Joint {
                    name: j.name.clone(),
                    origin: at,
                    axis,
                });
                fixed = Isometry3::identity();
            }
            _ => {
                return Err(CliError(format!(
                    "{place}: joint `{}` is {:?}: the chain from `{base}` to `{tool}` may hold only revolute, continuous and fixed joints; fix: choose links with a revolute chain between them",
                    j.name, j.joint_type
                )))
            }
        }
    }
    if joints.len() < 6 {
        return Err(CliError(format!(
            "{place}: the chain from `{base}` to `{tool}` has {} moving joints, fewer than the 6 a tool pose needs; fix: choose the arm's base and tool links",
            joints.len()
        )));
    }
    let rest = limits
        .iter()
        .map(|l| {
            if l.lower.is_finite() && l.upper.is_finite() {
                (l.lower + l.upper) / 2.0
            } else {
                0.0
            }
        })
        .collect();
    Ok(Arm {
        name: robot.name.clone(),
        chain: Chain {
            joints,
            tool: fixed,
        },
        joints: limits,
        rest,
    })
}
