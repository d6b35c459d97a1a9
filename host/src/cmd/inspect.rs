//! `teachonce inspect`: a program's frames, segments, thresholds and sizes, its
//! behavior (resources and Mealy machine), and optionally its adaptations to scenes.

use std::path::PathBuf;

use teachonce_core::{
    MotionMeter, SegmentKind, BYTES_PER_FRAME, BYTES_PER_SAMPLE, BYTES_PER_SEGMENT, NO_FRAME,
    PROGRAM_OVERHEAD,
};

use super::timing::TimingArgs;
use super::{Model, ObjectsArgs};
use crate::error::CliResult;
use crate::explain::{frame_label, segment_label};
use crate::format::program_file::{load_program_with_notes, HostDescriptor, HostProgram};
use crate::pipeline::{
    adapt_to, behavior_of, duration_line, explain_scaling, motion_lines, motion_of, read_new_scene,
    setpoints,
};

/// Arguments of `teachonce inspect`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Program file.
    pub program: PathBuf,
    /// Also adapt to these scenes and report peak speeds against the demonstration.
    #[arg(long)]
    pub scene: Vec<PathBuf>,
    /// Machine-readable output.
    #[arg(long)]
    pub json: bool,
    /// The transfer model and the blend.
    #[command(flatten)]
    pub model: Model,
    /// How the scene's objects are matched to the program's frames.
    #[command(flatten)]
    pub objects: ObjectsArgs,
    /// How the adaptations are timed (as `adapt`).
    #[command(flatten)]
    pub timing: TimingArgs,
}

/// `teachonce inspect`.
pub fn run(args: &Args) -> CliResult<()> {
    let (program_path, scenes, json) = (&args.program, &args.scene, args.json);
    let config = &args.model.config();
    let (program, notes) = load_program_with_notes(program_path)?;
    let stored = notes.behavior.is_some();
    let behavior = behavior_of(program_path, &program, &notes)?;
    let file_bytes = std::fs::metadata(program_path)
        .map(|m| m.len())
        .unwrap_or(0);
    let frames = program.frames();
    let mut demo_meter = MotionMeter::new();
    for s in program.samples() {
        demo_meter.push(s.sample.t, &s.sample.pose);
    }
    let demo_motion = demo_meter.stats();
    let ram = PROGRAM_OVERHEAD
        + program.samples().len() * BYTES_PER_SAMPLE
        + frames.len() * BYTES_PER_FRAME
        + program.segments().len() * BYTES_PER_SEGMENT;
    let mut adaptations = Vec::new();
    for path in scenes {
        let scene = read_new_scene(
            path,
            &program,
            &behavior.resources,
            args.objects.strict_objects,
        )?;
        let adapted = adapt_to(&program, &scene, config)?;
        let scaling = args.timing.scaling();
        let rows = setpoints(&adapted, None, scaling.as_ref())
            .map_err(|e| explain_scaling(e, &program, &scene, scaling.as_ref()))?;
        let (_, result) = motion_of(&program, &rows);
        let duration = duration_line(&program, &rows, scaling.as_ref());
        adaptations.push((path.clone(), adapted.report(), result, duration));
    }
    if json {
        let value = serde_json::json!({
            "program": program_path.display().to_string(),
            "samples": program.samples().len(),
            "duration_s": program.duration(),
            "has_gripper": program.has_gripper(),
            "conditioning": notes.condition,
            "frames": frames.iter().enumerate().map(|(i, f)| serde_json::json!({
                "index": i, "name": f.name.as_str(), "kind": f.kind.as_str(),
                "position": f.pose.position, "orientation_wxyz": f.pose.orientation,
                "radius": f.radius, "d_max": f.d_max, "d_blend": f.d_blend,
            })).collect::<Vec<_>>(),
            "segments": segments_json(&program),
            "behavior": behavior_json(&behavior, stored),
            "bytes": {"file": file_bytes, "ram_used": ram, "per_sample": BYTES_PER_SAMPLE,
                      "per_frame": BYTES_PER_FRAME, "per_segment": BYTES_PER_SEGMENT, "overhead": PROGRAM_OVERHEAD},
            "demonstration_motion": demo_motion,
            "adaptations": adaptations.iter().map(|(p, r, m, _)| serde_json::json!({
                "scene": p.display().to_string(), "moved_frames": r.moved_frames,
                "squashed_transfers": r.squashed_transfers, "motion": m, "ratio": m.ratio_to(&demo_motion),
            })).collect::<Vec<_>>(),
        });
        return super::print_json(&value);
    }
    println!(
        "{}: {} samples over {:.3} s{}",
        program_path.display(),
        program.samples().len(),
        program.duration(),
        if program.has_gripper() {
            ", with gripper"
        } else {
            ""
        }
    );
    match &notes.condition {
        Some(c) => println!(
            "conditioned at learning: {} of {} recorded samples were repeats (merged), {} thinned (closer than the minimum step); stored path within {:.3} mm and {:.4} rad of the recording (max), times moved <= {:.1} ms; {} clock steps above the gap limit, longest {:.3} s at sample {}",
            c.merged,
            c.samples_in,
            c.thinned(),
            c.max_position_deviation * 1e3,
            c.max_orientation_deviation,
            c.max_time_shift * 1e3,
            c.gaps,
            c.longest_step,
            c.longest_step_at
        ),
        None => println!("not conditioned at learning (--no-condition, or a version 1 file)"),
    }
    println!("frames (d_max / d_blend in metres):");
    for (i, f) in frames.iter().enumerate() {
        println!(
            "  {:<28} at [{:.3}, {:.3}, {:.3}]  radius {:.3}  d_max {:.4}  d_blend {:.4}",
            frame_label(frames, i),
            f.pose.position[0],
            f.pose.position[1],
            f.pose.position[2],
            f.radius,
            f.d_max,
            f.d_blend
        );
    }
    println!("segments:");
    for (k, s) in program.segments().iter().enumerate() {
        let t = |j: u32| {
            program
                .samples()
                .get(j as usize)
                .map_or(0.0, |x| x.sample.t)
        };
        println!(
            "  {k:>3}: samples {:>5}..={:<5} t {:>7.3}..{:<7.3} s  {}",
            s.first,
            s.last,
            t(s.first),
            t(s.last),
            segment_label(frames, &s.kind)
        );
    }
    println!(
        "resources {}",
        if stored {
            "as stored at learning"
        } else {
            "extracted from the program (a file from before behaviors: no name required)"
        }
    );
    print!("{behavior}");
    println!(
        "bytes: file {file_bytes}; core RAM in use {ram} = {} samples x {BYTES_PER_SAMPLE} + {} frames x {BYTES_PER_FRAME} + {} segments x {BYTES_PER_SEGMENT} + {PROGRAM_OVERHEAD}",
        program.samples().len(),
        frames.len(),
        program.segments().len()
    );
    println!("demonstration motion: peak speed {:.3} m/s, angular {:.3} rad/s, acceleration {:.3} m/s^2, angular {:.3} rad/s^2", demo_motion.peak_speed, demo_motion.peak_angular_speed, demo_motion.peak_acceleration, demo_motion.peak_angular_acceleration);
    for (path, report, motion, duration) in &adaptations {
        println!(
            "adapted to {} ({} frames moved):",
            path.display(),
            report.moved_frames
        );
        println!("  {duration}");
        for line in motion_lines(&demo_motion, motion) {
            println!("  {line}");
        }
    }
    Ok(())
}

/// The segments of `program` as JSON (`inspect --json`, `learn --json`).
pub fn segments_json(program: &HostProgram) -> serde_json::Value {
    program
        .segments()
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let (kind, from, to) = match s.kind {
                SegmentKind::Object { frame } => ("object", frame, frame),
                SegmentKind::Transfer { from, to } => ("transfer", from, to),
            };
            let blend_samples = (s.first..=s.last)
                .filter(|&j| {
                    program
                        .samples()
                        .get(j as usize)
                        .is_some_and(|x| x.blend_frame != NO_FRAME)
                })
                .count();
            serde_json::json!({"index": k, "kind": kind, "from_frame": from, "to_frame": to,
                "first_sample": s.first, "last_sample": s.last, "blend_samples": blend_samples})
        })
        .collect()
}

/// The behavior in `inspect --json`: resources and the Mealy machine.
fn behavior_json(behavior: &HostDescriptor, stored: bool) -> serde_json::Value {
    let r = &behavior.resources;
    let frame_name = |frame: u8| r.need(frame).map(|n| n.name.as_str());
    serde_json::json!({
        "name": behavior.name.as_str(),
        "resources_stored": stored,
        "arm": true,
        "gripper": r.gripper,
        "objects": r.objects.iter().map(|n| serde_json::json!({
            "frame": n.frame, "kind": n.kind.as_str(), "name": n.name.as_str(),
            "name_required": n.name_required, "position": n.position,
        })).collect::<Vec<_>>(),
        "holds": r.holds.iter().map(|h| serde_json::json!({
            "frame": h.frame, "object": frame_name(h.frame), "grasp_state": h.grasp,
            "release_state": h.release, "grasp_sample": h.grasp_sample,
            "release_sample": h.release_sample,
        })).collect::<Vec<_>>(),
        "states": behavior.machine.states.iter().enumerate().map(|(k, s)| {
            let (kind, from, to) = match s.action.kind {
                SegmentKind::Object { frame } => ("object", frame, frame),
                SegmentKind::Transfer { from, to } => ("transfer", from, to),
            };
            serde_json::json!({
                "index": k,
                "condition": s.condition.frames.iter().map(|f| frame_name(*f)).collect::<Vec<_>>(),
                "action": {"kind": kind, "from_frame": from, "to_frame": to,
                    "first_sample": s.action.first, "last_sample": s.action.last,
                    "duration_s": s.action.duration},
            })
        }).collect::<Vec<_>>(),
    })
}
