//! The transform tree of a recording (ROS tf): every frame's pose in its parent,
//! over time, and the pose of one frame in another at any instant, as tf2's
//! `lookupTransform` gives it.
//!
//! The rules, tf2's: every frame has one parent; a transform of `/tf_static`
//! holds at all times (a later one replaces it); the transforms of an edge of
//! `/tf` are kept in stamp order whatever order they arrived in, and a second
//! transform at a stamp already held is ignored (tf2 warns `TF_REPEATED_DATA` and
//! keeps the first); between two stamps an edge is interpolated (position
//! linearly, orientation by slerp on the shorter arc); before its first or after
//! its last stamp it is unknown (tf2's extrapolation error). A chain from one
//! frame to another goes up to their lowest common ancestor and down again.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::bag::TransformStamped;

/// A stamp: nanoseconds on the recording's clock.
pub type Stamp = i64;

/// Seconds, for messages.
fn seconds(t: Stamp) -> String {
    format!("{:.9} s", t as f64 * 1e-9)
}

/// A problem with the tree or a lookup in it. Display is one line with the fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TfError {
    /// A frame is not in the tree.
    #[error("frame `{frame}` is not in the tf tree; frames present: {present}; fix: name one of these frames")]
    UnknownFrame {
        /// The frame.
        frame: String,
        /// The frames present.
        present: String,
    },
    /// Two frames have no common ancestor.
    #[error("broken tf chain: no transform connects `{from}` (tree root `{from_root}`) and `{to}` (tree root `{to_root}`); fix: record the transform that joins the two trees (often a /tf_static one)")]
    Broken {
        /// The frame the pose is wanted in.
        from: String,
        /// Its tree's root.
        from_root: String,
        /// The frame whose pose is wanted.
        to: String,
        /// Its tree's root.
        to_root: String,
    },
    /// A frame was given two parents.
    #[error("frame `{frame}` has two parents, `{first}` and `{second}` (tf allows one); fix: record one tf tree")]
    TwoParents {
        /// The child frame.
        frame: String,
        /// Its first parent.
        first: String,
        /// The other.
        second: String,
    },
    /// A frame's parent transform is published both static and not.
    #[error(
        "the transform {parent} -> {frame} is on both /tf and /tf_static; fix: publish it on one"
    )]
    StaticAndMoving {
        /// The child frame.
        frame: String,
        /// Its parent.
        parent: String,
    },
    /// A transform is not finite or its quaternion is zero.
    #[error("the transform {parent} -> {frame} at {} is not a valid pose (non-finite or zero quaternion); fix: check the recording", seconds(*.stamp))]
    BadTransform {
        /// The child frame.
        frame: String,
        /// Its parent.
        parent: String,
        /// Its stamp.
        stamp: Stamp,
    },
    /// A moving transform is asked for outside its stamps.
    #[error("the transform {parent} -> {frame} is known from {} to {}, not at {}; fix: choose a time inside the recording of that transform", seconds(*.first), seconds(*.last), seconds(*.at))]
    Extrapolation {
        /// The child frame.
        frame: String,
        /// Its parent.
        parent: String,
        /// The instant asked for.
        at: Stamp,
        /// Its first stamp.
        first: Stamp,
        /// Its last stamp.
        last: Stamp,
    },
    /// The chain has no moving transform, so it defines no samples.
    #[error("the tf chain from `{from}` to `{to}` is static only (/tf_static): it gives no samples over time; fix: name the moving tool frame")]
    Static {
        /// The frame the pose is wanted in.
        from: String,
        /// The frame whose pose is wanted.
        to: String,
    },
    /// The chain's moving transforms have no instant in common.
    #[error("the moving transforms of the tf chain from `{from}` to `{to}` have no instant in common; fix: check that they were recorded at the same time")]
    Disjoint {
        /// The frame the pose is wanted in.
        from: String,
        /// The frame whose pose is wanted.
        to: String,
    },
}

/// A frame's pose in its parent.
#[derive(Debug, Clone, PartialEq)]
struct Edge {
    parent: String,
    /// Published on `/tf_static`: one pose at all times.
    is_static: bool,
    /// In stamp order, one per stamp (one, stamp ignored, when static).
    poses: Vec<(Stamp, Isometry3<f64>)>,
}

impl Edge {
    /// The pose at `t`, interpolated between the neighbouring stamps.
    fn at(&self, child: &str, t: Stamp) -> Result<Isometry3<f64>, TfError> {
        let extrapolation = || TfError::Extrapolation {
            frame: child.to_string(),
            parent: self.parent.clone(),
            at: t,
            first: self.poses.first().map_or(0, |p| p.0),
            last: self.poses.last().map_or(0, |p| p.0),
        };
        if self.is_static {
            return self.poses.first().map(|p| p.1).ok_or_else(extrapolation);
        }
        let after = self.poses.partition_point(|p| p.0 < t);
        match (self.poses.get(after), after.checked_sub(1)) {
            (Some(&(stamp, pose)), _) if stamp == t => Ok(pose),
            (Some(&(t1, p1)), Some(before)) => {
                let &(t0, p0) = self.poses.get(before).ok_or_else(extrapolation)?;
                Ok(interpolate(&p0, &p1, (t - t0) as f64 / (t1 - t0) as f64))
            }
            _ => Err(extrapolation()),
        }
    }
}

/// tf2's interpolation: position linearly, orientation by slerp on the shorter arc.
fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let position = a.translation.vector.lerp(&b.translation.vector, s);
    let q0 = a.rotation;
    let q1 = if q0.coords.dot(&b.rotation.coords) < 0.0 {
        UnitQuaternion::new_unchecked(-b.rotation.into_inner())
    } else {
        b.rotation
    };
    // Nearly equal orientations have no well-defined slerp axis; their nlerp is exact enough.
    let rotation = q0
        .try_slerp(&q1, s, 1e-12)
        .unwrap_or_else(|| q0.nlerp(&q1, s));
    Isometry3::from_parts(Translation3::from(position), rotation)
}

/// A ROS transform as an isometry, if it is one.
fn isometry(t: &crate::bag::Transform) -> Option<Isometry3<f64>> {
    let (v, q) = (t.translation, t.rotation);
    let values = [v.x, v.y, v.z, q.w, q.x, q.y, q.z];
    let norm = (q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z).sqrt();
    (values.iter().all(|c| c.is_finite()) && norm > 1e-9).then(|| {
        Isometry3::from_parts(
            Translation3::new(v.x, v.y, v.z),
            UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
        )
    })
}

/// The path from one frame to another through the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    from: String,
    to: String,
    /// From `from` up to the common ancestor (exclusive): their edges are inverted.
    up: Vec<String>,
    /// From `to` up to the common ancestor (exclusive).
    down: Vec<String>,
}

/// The transform tree of a recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TfTree {
    /// By child frame.
    edges: BTreeMap<String, Edge>,
    /// Moving transforms ignored because their edge already had one at their stamp.
    pub repeated: usize,
    /// Moving transforms that arrived after a later-stamped one of their edge.
    pub out_of_order: usize,
}

impl TfTree {
    /// An empty tree.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one transform of `/tf` (`is_static` false) or `/tf_static`.
    pub fn insert(&mut self, t: &TransformStamped, is_static: bool) -> Result<(), TfError> {
        let (child, parent) = (&t.child_frame_id, &t.header.frame_id);
        let stamp = t.header.stamp.nanos();
        let pose = isometry(&t.transform).ok_or_else(|| TfError::BadTransform {
            frame: child.clone(),
            parent: parent.clone(),
            stamp,
        })?;
        self.insert_pose(child, parent, stamp, pose, is_static)
    }

    /// Adds the pose of `child` in `parent` at `stamp`.
    pub fn insert_pose(
        &mut self,
        child: &str,
        parent: &str,
        stamp: Stamp,
        pose: Isometry3<f64>,
        is_static: bool,
    ) -> Result<(), TfError> {
        let edge = self.edges.entry(child.to_string()).or_insert_with(|| Edge {
            parent: parent.to_string(),
            is_static,
            poses: Vec::new(),
        });
        if edge.parent != parent {
            return Err(TfError::TwoParents {
                frame: child.to_string(),
                first: edge.parent.clone(),
                second: parent.to_string(),
            });
        }
        if edge.is_static != is_static {
            return Err(TfError::StaticAndMoving {
                frame: child.to_string(),
                parent: parent.to_string(),
            });
        }
        if is_static {
            edge.poses = vec![(stamp, pose)];
            return Ok(());
        }
        let at = edge.poses.partition_point(|p| p.0 < stamp);
        if edge.poses.get(at).is_some_and(|p| p.0 == stamp) {
            self.repeated += 1;
        } else {
            if at < edge.poses.len() {
                self.out_of_order += 1;
            }
            edge.poses.insert(at, (stamp, pose));
        }
        Ok(())
    }

    /// Every frame named in the tree, sorted, for messages.
    pub fn frame_list(&self) -> String {
        let mut frames: Vec<&str> = self.edges.keys().map(String::as_str).collect();
        frames.extend(self.edges.values().map(|e| e.parent.as_str()));
        frames.sort_unstable();
        frames.dedup();
        if frames.is_empty() {
            return "none (no transforms recorded)".to_string();
        }
        let mut s = String::new();
        for f in frames {
            if !s.is_empty() {
                s.push_str(", ");
            }
            let _ = write!(s, "{f}");
        }
        s
    }

    /// `frame` and its ancestors up to the root, or why not.
    fn ancestors(&self, frame: &str) -> Result<Vec<String>, TfError> {
        let known =
            self.edges.contains_key(frame) || self.edges.values().any(|e| e.parent == frame);
        if !known {
            return Err(TfError::UnknownFrame {
                frame: frame.to_string(),
                present: self.frame_list(),
            });
        }
        let mut path = vec![frame.to_string()];
        let mut current = frame;
        while let Some(edge) = self.edges.get(current) {
            // One parent per frame: a path longer than the tree has a cycle.
            if path.len() > self.edges.len() {
                return Err(TfError::TwoParents {
                    frame: current.to_string(),
                    first: edge.parent.clone(),
                    second: "itself, through a cycle".to_string(),
                });
            }
            path.push(edge.parent.clone());
            current = &edge.parent;
        }
        Ok(path)
    }

    /// The chain that gives the pose of `to` in `from`.
    pub fn chain(&self, from: &str, to: &str) -> Result<Chain, TfError> {
        let mut up = self.ancestors(from)?;
        let mut down = self.ancestors(to)?;
        let Some(common) = down.iter().position(|f| up.contains(f)) else {
            return Err(TfError::Broken {
                from: from.to_string(),
                from_root: up.last().cloned().unwrap_or_default(),
                to: to.to_string(),
                to_root: down.last().cloned().unwrap_or_default(),
            });
        };
        let ancestor = down.get(common).cloned().unwrap_or_default();
        down.truncate(common);
        up.truncate(up.iter().position(|f| *f == ancestor).unwrap_or(0));
        Ok(Chain {
            from: from.to_string(),
            to: to.to_string(),
            up,
            down,
        })
    }

    fn edge(&self, child: &str) -> Result<&Edge, TfError> {
        self.edges.get(child).ok_or_else(|| TfError::UnknownFrame {
            frame: child.to_string(),
            present: self.frame_list(),
        })
    }

    /// The pose of the chain's `to` frame in its `from` frame at `t`.
    pub fn lookup(&self, chain: &Chain, t: Stamp) -> Result<Isometry3<f64>, TfError> {
        // The common ancestor's pose of each end, composed up its edges.
        let in_ancestor = |path: &[String]| -> Result<Isometry3<f64>, TfError> {
            let mut pose = Isometry3::identity();
            for child in path {
                pose = self.edge(child)?.at(child, t)? * pose;
            }
            Ok(pose)
        };
        Ok(in_ancestor(&chain.up)?.inverse() * in_ancestor(&chain.down)?)
    }

    /// The instants at which the chain is sampled: every stamp of its moving
    /// transforms at which all of them are known (between the latest first
    /// stamp and the earliest last one), in order.
    pub fn stamps(&self, chain: &Chain) -> Result<Vec<Stamp>, TfError> {
        let mut moving = Vec::new();
        for child in chain.up.iter().chain(&chain.down) {
            let edge = self.edge(child)?;
            if !edge.is_static {
                moving.push(edge);
            }
        }
        if moving.is_empty() {
            return Err(TfError::Static {
                from: chain.from.clone(),
                to: chain.to.clone(),
            });
        }
        let first = moving
            .iter()
            .filter_map(|e| e.poses.first())
            .map(|p| p.0)
            .max();
        let last = moving
            .iter()
            .filter_map(|e| e.poses.last())
            .map(|p| p.0)
            .min();
        let mut stamps: Vec<Stamp> = moving
            .iter()
            .flat_map(|e| e.poses.iter().map(|p| p.0))
            .filter(|t| first.is_some_and(|f| *t >= f) && last.is_some_and(|l| *t <= l))
            .collect();
        stamps.sort_unstable();
        stamps.dedup();
        if stamps.is_empty() {
            return Err(TfError::Disjoint {
                from: chain.from.clone(),
                to: chain.to.clone(),
            });
        }
        Ok(stamps)
    }
}

/// A rotation about z by `angle`, for tests.
#[cfg(test)]
fn yaw(angle: f64, x: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), angle),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chains_static_and_moving_edges_and_interpolates() {
        let mut tree = TfTree::new();
        tree.insert_pose("base", "world", 0, yaw(0.5, 1.0), true)
            .unwrap();
        tree.insert_pose("tool", "flange", 0, yaw(0.0, 0.1), true)
            .unwrap();
        // Out of order and repeated (the repeat, with other values, is ignored).
        for (t, a) in [(20, 0.4), (0, 0.0), (10, 0.2), (10, 9.0)] {
            tree.insert_pose("flange", "base", t, yaw(a, 0.0), false)
                .unwrap();
        }
        assert_eq!((tree.out_of_order, tree.repeated), (2, 1));
        let chain = tree.chain("world", "tool").unwrap();
        assert_eq!(tree.stamps(&chain).unwrap(), vec![0, 10, 20]);
        // Halfway between 10 and 20: yaw 0.3 in the base, 0.8 in the world.
        let p = tree.lookup(&chain, 15).unwrap();
        let expected = yaw(0.5, 1.0) * yaw(0.3, 0.0) * yaw(0.0, 0.1);
        assert!((p.translation.vector - expected.translation.vector).norm() < 1e-12);
        assert!(p.rotation.angle_to(&expected.rotation) < 1e-12);
        // The other way round is the inverse.
        let back = tree.chain("tool", "world").unwrap();
        let q = tree.lookup(&back, 15).unwrap() * p;
        assert!(q.translation.vector.norm() < 1e-12 && q.rotation.angle() < 1e-9);
        assert!(matches!(
            tree.lookup(&chain, 21),
            Err(TfError::Extrapolation {
                at: 21,
                first: 0,
                last: 20,
                ..
            })
        ));
    }

    #[test]
    fn refuses_unknown_frames_broken_chains_and_two_parents() {
        let mut tree = TfTree::new();
        tree.insert_pose("tool", "base", 0, yaw(0.0, 0.0), false)
            .unwrap();
        tree.insert_pose("cup", "table", 0, yaw(0.0, 0.0), true)
            .unwrap();
        let e = tree.chain("base", "gripper").unwrap_err().to_string();
        assert!(
            e.contains("`gripper`") && e.contains("base, cup, table, tool"),
            "{e}"
        );
        let e = tree.chain("base", "cup").unwrap_err();
        assert!(
            matches!(&e, TfError::Broken { to_root, .. } if to_root == "table"),
            "{e}"
        );
        let e = tree
            .insert_pose("tool", "table", 1, yaw(0.0, 0.0), false)
            .unwrap_err();
        assert!(matches!(e, TfError::TwoParents { .. }), "{e}");
        let chain = tree.chain("table", "cup").unwrap();
        assert!(matches!(tree.stamps(&chain), Err(TfError::Static { .. })));
    }
}
