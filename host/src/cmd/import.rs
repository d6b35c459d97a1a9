//! `teachonce import`: a demonstration CSV and its scene JSON from a ROS 2 bag
//! (MCAP): the tool pose from the tf tree or a PoseStamped topic, the gripper
//! from a JointState joint, the objects from tf frames.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;

use crate::atomic::write_atomic;
use crate::bag::{read_bag, Bag, JointState, PoseStamped, TfMessage};
use crate::error::{write_error, CliError, CliResult};
use crate::format::demo_csv::{format_demo, parse_demo, Demo, DemoRow, QuaternionOrder};
use crate::format::scene::{format_scene, parse_scene, ObjectF64, PoseF64, SceneFile};
use crate::tf::{Chain, Stamp, TfTree};

/// Arguments of `teachonce import`.
// The field docs are clap's help text, where `[:KIND]` is meant literally.
#[allow(rustdoc::broken_intra_doc_links)]
#[derive(clap::Args, Debug)]
pub struct Args {
    /// ROS 2 bag in MCAP (the `.mcap` file of a `ros2 bag record -s mcap` directory).
    pub bag: PathBuf,
    /// Demonstration CSV to write: `t,x,y,z,qw,qx,qy,qz[,gripper]`, t from the first
    /// sample, one row per stamp of the tool's moving transforms (or pose messages).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Scene JSON to write: the tool pose as `start` and the --object frames, at the
    /// first sample (or at --scene-at).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Take the scene at this time, seconds on the CSV's clock, instead of at the
    /// first sample: a new scene for `adapt`, from any instant of the bag.
    #[arg(long, requires = "scene")]
    pub scene_at: Option<f64>,
    /// The robot base frame, in which every pose is written (with --pose-topic:
    /// by default the messages' own frame).
    #[arg(long, required_unless_present = "pose_topic")]
    pub base_frame: Option<String>,
    /// The tool frame, whose pose in the base frame (chained through /tf and
    /// /tf_static) is the demonstration.
    #[arg(
        long,
        required_unless_present = "pose_topic",
        conflicts_with = "pose_topic"
    )]
    pub tool_frame: Option<String>,
    /// A geometry_msgs/msg/PoseStamped topic with the tool pose, instead of tf.
    #[arg(long)]
    pub pose_topic: Option<String>,
    /// The sensor_msgs/msg/JointState joint that gives the gripper opening:
    /// opening (m) = --gripper-scale x position + --gripper-offset, interpolated
    /// linearly to each sample's stamp (held before the first and after the last
    /// joint state).
    #[arg(long)]
    pub gripper_joint: Option<String>,
    /// Metres of opening per unit of joint position (2 for one finger of a
    /// symmetric two-finger gripper whose joint is the finger's travel).
    #[arg(
        long,
        default_value_t = 1.0,
        allow_negative_numbers = true,
        requires = "gripper_joint"
    )]
    pub gripper_scale: f64,
    /// Opening (m) at joint position 0.
    #[arg(
        long,
        default_value_t = 0.0,
        allow_negative_numbers = true,
        requires = "gripper_joint"
    )]
    pub gripper_offset: f64,
    /// The JointState topic.
    #[arg(long, default_value = "/joint_states")]
    pub joint_topic: String,
    /// An object of the scene from a tf frame: NAME=FRAME[:KIND[:RADIUS]] (kind:
    /// the name by default; radius in metres, 0 by default). Repeatable.
    #[arg(long, value_parser = parse_object, value_name = "NAME=FRAME[:KIND[:RADIUS]]")]
    pub object: Vec<ObjectSpec>,
    /// Import from this time on, seconds after the bag's first tool sample.
    #[arg(long)]
    pub from: Option<f64>,
    /// Import up to this time, seconds after the bag's first tool sample.
    #[arg(long)]
    pub to: Option<f64>,
    /// The topic of the moving transforms.
    #[arg(long, default_value = "/tf")]
    pub tf_topic: String,
    /// The topic of the static transforms.
    #[arg(long, default_value = "/tf_static")]
    pub tf_static_topic: String,
}

/// `--object NAME=FRAME[:KIND[:RADIUS]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSpec {
    /// The object's name in the scene.
    pub name: String,
    /// The tf frame of the object.
    pub frame: String,
    /// Its kind.
    pub kind: String,
    /// Its radius, metres.
    pub radius: f64,
}

/// Parses `--object`.
fn parse_object(text: &str) -> Result<ObjectSpec, String> {
    let bad =
        || format!("`{text}` is not NAME=FRAME[:KIND[:RADIUS]], e.g. cube=cube_link:cube:0.03");
    let (name, rest) = text.split_once('=').ok_or_else(bad)?;
    let mut parts = rest.splitn(3, ':');
    let frame = parts.next().filter(|f| !f.is_empty()).ok_or_else(bad)?;
    let kind = parts.next().filter(|k| !k.is_empty()).unwrap_or(name);
    let radius = match parts.next() {
        Some(r) => r
            .parse::<f64>()
            .ok()
            .filter(|r| r.is_finite() && *r >= 0.0)
            .ok_or_else(|| format!("`{text}`: radius `{r}` is not a number of metres >= 0"))?,
        None => 0.0,
    };
    if name.is_empty() {
        return Err(bad());
    }
    Ok(ObjectSpec {
        name: name.to_string(),
        frame: frame.to_string(),
        kind: kind.to_string(),
        radius,
    })
}

/// `teachonce import`.
pub fn run(args: &Args) -> CliResult<()> {
    let outputs: Vec<&Path> = [&args.output, &args.scene]
        .into_iter()
        .flatten()
        .map(PathBuf::as_path)
        .collect();
    if outputs.is_empty() {
        return Err(CliError(
            "nothing to write; fix: give -o DEMO.csv, --scene SCENE.json or both".to_string(),
        ));
    }
    for out in &outputs {
        crate::atomic::check_output(out, &[&args.bag]).map_err(|e| CliError(e.to_string()))?;
    }
    if let (Some(csv), Some(scene)) = (&args.output, &args.scene) {
        if csv == scene {
            return Err(CliError(format!(
                "{}: given as both -o and --scene; fix: name two files",
                csv.display()
            )));
        }
    }
    let bag = read_bag(&args.bag).map_err(CliError::from_display)?;
    let imported = import(&bag, args)?;
    // Everything is computed and checked before the first file is written.
    if let Some(path) = &args.output {
        write_atomic(path, imported.csv.as_bytes()).map_err(|e| write_error(path, &e))?;
        println!(
            "wrote {}: {} samples over {:.3} s, the pose of `{}` in `{}`{}{}",
            path.display(),
            imported.samples,
            imported.duration,
            imported.tool,
            imported.base,
            args.gripper_joint
                .as_ref()
                .map_or(String::new(), |j| format!(
                    ", gripper = {} x {j} + {} m",
                    args.gripper_scale, args.gripper_offset
                )),
            imported.tf_note
        );
    }
    if let Some(path) = &args.scene {
        write_atomic(path, imported.scene.as_bytes()).map_err(|e| write_error(path, &e))?;
        println!(
            "wrote {}: the start and {} object{} at t = {} s",
            path.display(),
            args.object.len(),
            if args.object.len() == 1 { "" } else { "s" },
            args.scene_at.unwrap_or(0.0)
        );
    }
    Ok(())
}

/// What an import gives: the files' text and what the summary says.
struct Imported {
    csv: String,
    scene: String,
    samples: usize,
    duration: f64,
    base: String,
    tool: String,
    /// How many transforms were reordered or ignored, or nothing.
    tf_note: String,
}

/// One error line that names the bag.
fn in_bag(bag: &Bag, e: impl std::fmt::Display) -> CliError {
    CliError(format!("{}: {e}", bag.name()))
}

/// The tf tree of the bag, the pose topic's poses added as the moving frame
/// named by the topic; returns it with the base and the tool frame.
fn tree_of(bag: &Bag, args: &Args) -> CliResult<(TfTree, String, String)> {
    let mut tree = TfTree::new();
    // The tool frame moves on /tf; objects may be on /tf_static alone.
    let tf_needed =
        args.tool_frame.is_some() || (!args.object.is_empty() && !bag.has(&args.tf_static_topic));
    let needed = if args.tool_frame.is_some() {
        "--tool-frame"
    } else {
        "--object"
    };
    if bag.has(&args.tf_static_topic) {
        for m in bag
            .decode::<TfMessage>(&args.tf_static_topic, "static transforms")
            .map_err(CliError::from_display)?
        {
            for t in &m.transforms {
                tree.insert(t, true).map_err(|e| in_bag(bag, e))?;
            }
        }
    }
    if tf_needed || bag.has(&args.tf_topic) {
        for m in bag
            .decode::<TfMessage>(&args.tf_topic, needed)
            .map_err(CliError::from_display)?
        {
            for t in &m.transforms {
                tree.insert(t, false).map_err(|e| in_bag(bag, e))?;
            }
        }
    }
    let (Some(topic), None) = (&args.pose_topic, &args.tool_frame) else {
        let tool = args.tool_frame.clone().unwrap_or_default();
        return Ok((tree, args.base_frame.clone().unwrap_or_default(), tool));
    };
    let poses = bag
        .decode::<PoseStamped>(topic, "--pose-topic")
        .map_err(CliError::from_display)?;
    let Some(first) = poses.first() else {
        return Err(in_bag(
            bag,
            format!("topic {topic} has no messages; fix: record the tool pose"),
        ));
    };
    let base = args
        .base_frame
        .clone()
        .unwrap_or_else(|| first.header.frame_id.clone());
    for m in &poses {
        let transform = crate::bag::Transform {
            translation: m.pose.position,
            rotation: m.pose.orientation,
        };
        let stamped = crate::bag::TransformStamped {
            header: m.header.clone(),
            child_frame_id: topic.clone(),
            transform,
        };
        tree.insert(&stamped, false).map_err(|e| in_bag(bag, e))?;
    }
    Ok((tree, base, topic.clone()))
}

/// The gripper opening at each of `stamps` from the joint's states.
fn gripper_at(bag: &Bag, args: &Args, joint: &str, stamps: &[Stamp]) -> CliResult<Vec<f64>> {
    let states = bag
        .decode::<JointState>(&args.joint_topic, "--gripper-joint")
        .map_err(CliError::from_display)?;
    let mut track: Vec<(Stamp, f64)> = states
        .iter()
        .filter_map(|s| {
            let i = s.name.iter().position(|n| n == joint)?;
            Some((s.header.stamp.nanos(), *s.position.get(i)?))
        })
        .collect();
    // Stamp order, the first of equal stamps kept (the rule of tf).
    track.sort_by_key(|p| p.0);
    track.dedup_by_key(|p| p.0);
    if track.is_empty() {
        let mut names: Vec<&str> = states
            .iter()
            .flat_map(|s| s.name.iter().map(String::as_str))
            .collect();
        names.sort_unstable();
        names.dedup();
        return Err(in_bag(
            bag,
            format!(
                "no joint `{joint}` with a position on {}; joints present: {}; fix: name one of these joints",
                args.joint_topic,
                if names.is_empty() { "none".to_string() } else { names.join(", ") }
            ),
        ));
    }
    Ok(stamps
        .iter()
        .map(|&t| {
            let after = track.partition_point(|p| p.0 < t);
            let position = match (
                after.checked_sub(1).and_then(|b| track.get(b)),
                track.get(after),
            ) {
                (_, Some(&(t1, p1))) if t1 == t => p1,
                (Some(&(t0, p0)), Some(&(t1, p1))) => {
                    p0 + (p1 - p0) * ((t - t0) as f64 / (t1 - t0) as f64)
                }
                (Some(&(_, p)), None) | (None, Some(&(_, p))) => p,
                (None, None) => 0.0,
            };
            args.gripper_scale * position + args.gripper_offset
        })
        .collect())
}

/// A pose as written: position, and the quaternion scalar first, on the
/// hemisphere of `previous` so that the written orientations do not flip sign.
fn written_pose(pose: &Isometry3<f64>, previous: Option<&[f64; 4]>) -> PoseF64 {
    let v = pose.translation.vector;
    let q = pose.rotation.into_inner();
    let mut wxyz = [q.w, q.i, q.j, q.k];
    let norm = wxyz.iter().map(|c| c * c).sum::<f64>().sqrt();
    let dot: f64 = previous.map_or(1.0, |p| p.iter().zip(&wxyz).map(|(a, b)| a * b).sum());
    let sign = if dot < 0.0 { -1.0 } else { 1.0 };
    for c in &mut wxyz {
        *c *= sign / norm;
    }
    PoseF64 {
        position: [v.x, v.y, v.z],
        orientation_wxyz: wxyz,
    }
}

fn lookup(bag: &Bag, tree: &TfTree, chain: &Chain, t: Stamp) -> CliResult<Isometry3<f64>> {
    tree.lookup(chain, t).map_err(|e| in_bag(bag, e))
}

/// Seconds as a stamp offset.
fn nanos(seconds: f64) -> Stamp {
    (seconds * 1e9).round() as Stamp
}

/// Reads the demonstration and the scene out of `bag`.
fn import(bag: &Bag, args: &Args) -> CliResult<Imported> {
    let (tree, base, tool) = tree_of(bag, args)?;
    let chain = tree.chain(&base, &tool).map_err(|e| in_bag(bag, e))?;
    let all = tree.stamps(&chain).map_err(|e| in_bag(bag, e))?;
    let origin = all.first().copied().unwrap_or(0);
    let (from, to) = (
        args.from.map_or(Stamp::MIN, |s| origin + nanos(s)),
        args.to.map_or(Stamp::MAX, |s| origin + nanos(s)),
    );
    let stamps: Vec<Stamp> = all
        .into_iter()
        .filter(|t| (from..=to).contains(t))
        .collect();
    let (Some(&first), Some(&last)) = (stamps.first(), stamps.last()) else {
        return Err(in_bag(bag, "no tool sample in the time range --from/--to; fix: widen the range (times are seconds after the first tool sample)"));
    };

    let gripper = match &args.gripper_joint {
        Some(joint) => Some(gripper_at(bag, args, joint, &stamps)?),
        None => None,
    };
    let mut rows: Vec<DemoRow> = Vec::with_capacity(stamps.len());
    for (k, &t) in stamps.iter().enumerate() {
        let pose = written_pose(
            &lookup(bag, &tree, &chain, t)?,
            rows.last().map(|r| &r.orientation_wxyz),
        );
        rows.push(DemoRow {
            line: k + 2,
            t: (t - first) as f64 * 1e-9,
            position: pose.position,
            orientation_wxyz: pose.orientation_wxyz,
            gripper: gripper.as_ref().and_then(|g| g.get(k).copied()),
        });
    }
    let demo = Demo {
        rows,
        has_gripper: gripper.is_some(),
        quaternion_columns: QuaternionOrder::Wxyz,
    };
    let csv = format_demo(&demo);
    // What `learn` reads, checked now so that a refusal names the bag, not a file
    // that was never written.
    parse_demo(&args.bag.display().to_string(), &csv)
        .map_err(|e| CliError(format!("the imported demonstration is refused: {e}")))?;

    let at = first + nanos(args.scene_at.unwrap_or(0.0));
    let start = written_pose(&lookup(bag, &tree, &chain, at)?, None);
    let mut objects = Vec::with_capacity(args.object.len());
    for o in &args.object {
        let object_chain = tree.chain(&base, &o.frame).map_err(|e| in_bag(bag, e))?;
        objects.push(ObjectF64 {
            name: o.name.clone(),
            kind: o.kind.clone(),
            pose: written_pose(&lookup(bag, &tree, &object_chain, at)?, None),
            radius: o.radius,
            d_max: None,
            d_blend: None,
        });
    }
    let scene = format_scene(&SceneFile {
        start: Some(start),
        objects,
    });
    parse_scene(&args.bag.display().to_string(), &scene)
        .map_err(|e| CliError(format!("the imported scene is refused: {e}")))?;

    let tf_note = if tree.out_of_order + tree.repeated > 0 {
        format!(
            " (tf: {} transforms out of order, sorted by stamp; {} repeated stamps, the first kept)",
            tree.out_of_order, tree.repeated
        )
    } else {
        String::new()
    };
    Ok(Imported {
        csv,
        scene,
        samples: stamps.len(),
        duration: (last - first) as f64 * 1e-9,
        base,
        tool,
        tf_note,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn object_specs() {
        let o = parse_object("cube=cube_link:box:0.03").unwrap();
        assert_eq!(
            (o.name.as_str(), o.frame.as_str(), o.kind.as_str(), o.radius),
            ("cube", "cube_link", "box", 0.03)
        );
        let o = parse_object("pad=pad_link").unwrap();
        assert_eq!((o.kind.as_str(), o.radius), ("pad", 0.0));
        for bad in ["cube", "=f", "cube=", "cube=f:k:-1", "cube=f:k:x"] {
            assert!(parse_object(bad).is_err(), "{bad}");
        }
    }
}
