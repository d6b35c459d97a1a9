//! The `teachonce` subcommands. Each reads and checks all its inputs first and
//! writes its outputs last, atomically, so an error never leaves a partial file.

use std::path::{Path, PathBuf};

use teachonce_core::{
    adapt, learn, AdaptConfig, Adapted, LearnConfig, MotionMeter, MotionStats, Pose, SegmentKind,
    Setpoint, BYTES_PER_FRAME, BYTES_PER_SAMPLE, BYTES_PER_SEGMENT, NO_FRAME, PROGRAM_OVERHEAD,
};

use crate::atomic::write_atomic;
use crate::bridge::{
    demo_samples, empty_program, explain_adapt, explain_learn, frame_label, load_program, pose_f32,
    program_bytes, scene_objects, segment_label, CliError, CliResult, HostProgram, MAX_FRAMES,
    MAX_SAMPLES, MAX_SEGMENTS,
};
use crate::demo_csv::{read_demo, Demo, OutRow};
use crate::scene::{read_scene, SceneFile};

/// Learning options shared by `learn` and `demo`.
#[derive(Clone, Copy, Debug, Default)]
pub struct LearnOptions {
    /// Overrides the `d_max` rule (metres).
    pub d_max: Option<f64>,
    /// Overrides the `d_blend` rule (metres).
    pub d_blend: Option<f64>,
    /// Overrides the core (multiple of each object's radius) that stays rigid with it.
    pub core_scale: Option<f64>,
}

/// What `learn` produced.
pub struct Learned {
    /// The program.
    pub program: Box<HostProgram>,
    /// The container bytes written.
    pub bytes: Vec<u8>,
}

/// Reads a demonstration and its scene and learns a program (no output written).
pub fn learn_files(
    demo_path: &Path,
    scene_path: &Path,
    options: &LearnOptions,
) -> CliResult<Learned> {
    let demo = read_demo(demo_path).map_err(CliError::from_display)?;
    let scene = read_scene(scene_path).map_err(CliError::from_display)?;
    learn_parsed(&demo, demo_path, &scene, scene_path, options)
}

/// Learns from already parsed files (`eval` learns each file once this way).
pub fn learn_parsed(
    demo: &Demo,
    demo_path: &Path,
    scene: &SceneFile,
    scene_path: &Path,
    options: &LearnOptions,
) -> CliResult<Learned> {
    if demo.rows.len() > MAX_SAMPLES {
        return Err(explain_learn(
            teachonce_core::Error::TooManySamples {
                capacity: MAX_SAMPLES,
            },
            demo_path,
            demo,
            scene_path,
            scene,
        ));
    }
    let samples = demo_samples(demo);
    let objects = scene_objects(scene_path, scene)?;
    let config = LearnConfig {
        d_max: options.d_max.map(|v| v as f32),
        d_blend: options.d_blend.map(|v| v as f32),
        core_scale: options
            .core_scale
            .map_or(LearnConfig::default().core_scale, |v| v as f32),
        ..LearnConfig::default()
    };
    let mut program = empty_program();
    learn(&samples, &objects, &config, &mut program)
        .map_err(|e| explain_learn(e, demo_path, demo, scene_path, scene))?;
    program.set_has_gripper(demo.has_gripper);
    let bytes = program_bytes(&program)?;
    Ok(Learned { program, bytes })
}

/// `teachonce learn`.
pub fn learn_command(
    demo_path: &Path,
    scene_path: &Path,
    out: &Path,
    options: &LearnOptions,
) -> CliResult<()> {
    let learned = learn_files(demo_path, scene_path, options)?;
    write_atomic(out, &learned.bytes).map_err(|e| write_error(out, &e))?;
    let p = &learned.program;
    println!(
        "wrote {}: {} samples, {} frames, {} segments, {} bytes",
        out.display(),
        p.samples().len(),
        p.frames().len(),
        p.segments().len(),
        learned.bytes.len()
    );
    for (k, seg) in p.segments().iter().enumerate() {
        println!(
            "  segment {k}: samples {}..={}: {}",
            seg.first,
            seg.last,
            segment_label(p.frames(), &seg.kind)
        );
    }
    Ok(())
}

/// Reproduction options shared by `adapt`, `inspect`, `plot`, `demo`, `eval`.
#[derive(Clone, Copy, Debug, Default)]
pub struct AdaptOptions {
    /// Model and blend.
    pub config: AdaptConfig,
    /// Output rate in Hz; `None`: one row per demonstrated sample.
    pub rate: Option<f64>,
}

/// A scene file read and converted for the core.
pub struct NewScene {
    /// Path, for messages.
    pub path: PathBuf,
    /// As read.
    pub file: SceneFile,
    /// Robot start pose (the scene's `start`, else the demonstration's own start).
    pub start: Pose,
    /// Objects for the core.
    pub objects: Vec<teachonce_core::SceneObject>,
}

/// Reads a new scene for `program`.
pub fn read_new_scene(path: &Path, program: &HostProgram) -> CliResult<NewScene> {
    let file = read_scene(path).map_err(CliError::from_display)?;
    let objects = scene_objects(path, &file)?;
    let start = match &file.start {
        Some(p) => pose_f32(p),
        None => program
            .frames()
            .first()
            .map(|f| f.pose)
            .unwrap_or(Pose::IDENTITY),
    };
    Ok(NewScene {
        path: path.to_path_buf(),
        file,
        start,
        objects,
    })
}

/// Adapts `program` to `scene`.
pub fn adapt_to<'p>(
    program: &'p HostProgram,
    scene: &NewScene,
    config: &AdaptConfig,
) -> CliResult<Adapted<'p, MAX_SAMPLES, MAX_FRAMES, MAX_SEGMENTS>> {
    adapt(program, &scene.start, &scene.objects, config)
        .map_err(|e| explain_adapt(e, program, &scene.path, &scene.file))
}

/// The output rows of an adaptation: per demonstrated sample, or resampled.
pub fn setpoints(
    adapted: &Adapted<'_, MAX_SAMPLES, MAX_FRAMES, MAX_SEGMENTS>,
    rate: Option<f64>,
) -> Result<Vec<Setpoint>, teachonce_core::Error> {
    let blank = Setpoint {
        t: 0.0,
        pose: Pose::IDENTITY,
        gripper: 0.0,
        segment: 0,
    };
    match rate {
        None => {
            let mut out = vec![blank; adapted.len()];
            adapted.reproduce_into(&mut out)?;
            Ok(out)
        }
        Some(hz) => {
            let hz = hz as f32;
            let mut out = vec![blank; adapted.resample_len(hz)?];
            adapted.resample_into(hz, &mut out)?;
            Ok(out)
        }
    }
}

/// Peaks of the demonstration and of its adaptation, both taken at the demonstrated
/// samples so that the ratios do not depend on an output rate.
pub fn motion_of(
    program: &HostProgram,
    adapted: &Adapted<'_, MAX_SAMPLES, MAX_FRAMES, MAX_SEGMENTS>,
) -> Result<(MotionStats, MotionStats), teachonce_core::Error> {
    let mut demo = MotionMeter::new();
    let mut result = MotionMeter::new();
    for (j, s) in program.samples().iter().enumerate() {
        demo.push(s.sample.t, &s.sample.pose);
        let r = adapted.sample(j)?;
        result.push(r.t, &r.pose);
    }
    Ok((demo.stats(), result.stats()))
}

/// One line per quantity: result, demonstration, ratio.
pub fn motion_lines(demo: &MotionStats, result: &MotionStats) -> Vec<String> {
    let r = result.ratio_to(demo);
    vec![
        format!(
            "peak speed           {:>9.3} m/s     (demonstration {:>8.3}, x{:.2})",
            result.peak_speed, demo.peak_speed, r.peak_speed
        ),
        format!(
            "peak angular speed   {:>9.3} rad/s   (demonstration {:>8.3}, x{:.2})",
            result.peak_angular_speed, demo.peak_angular_speed, r.peak_angular_speed
        ),
        format!(
            "peak acceleration    {:>9.3} m/s^2   (demonstration {:>8.3}, x{:.2})",
            result.peak_acceleration, demo.peak_acceleration, r.peak_acceleration
        ),
        format!(
            "peak angular accel.  {:>9.3} rad/s^2 (demonstration {:>8.3}, x{:.2})",
            result.peak_angular_acceleration,
            demo.peak_angular_acceleration,
            r.peak_angular_acceleration
        ),
    ]
}

fn out_rows(program: &HostProgram, setpoints: &[Setpoint]) -> Vec<OutRow> {
    setpoints
        .iter()
        .map(|s| OutRow {
            t: s.t,
            position: s.pose.position,
            orientation_wxyz: s.pose.orientation,
            gripper: program.has_gripper().then_some(s.gripper),
            segment: u32::from(s.segment),
        })
        .collect()
}

/// `write_atomic` errors already name the file, the failed step and the fix.
pub(crate) fn write_error(path: &Path, e: &std::io::Error) -> CliError {
    let text = e.to_string();
    if text.contains("fix:") {
        CliError(text)
    } else {
        CliError(format!(
            "{}: cannot write: {text}; fix: check that the directory exists and is writable",
            path.display()
        ))
    }
}

/// `teachonce adapt`.
pub fn adapt_command(
    program_path: &Path,
    scene_path: &Path,
    out: &Path,
    options: &AdaptOptions,
) -> CliResult<()> {
    if let Some(rate) = options.rate {
        if !(rate.is_finite() && rate > 0.0) {
            return Err(CliError(format!(
                "--rate {rate}: must be a positive number of Hz; fix: e.g. --rate 1000"
            )));
        }
    }
    let program = load_program(program_path)?;
    let scene = read_new_scene(scene_path, &program)?;
    let adapted = adapt_to(&program, &scene, &options.config)?;
    let rows = setpoints(&adapted, options.rate)
        .map_err(|e| explain_adapt(e, &program, scene_path, &scene.file))?;
    let (demo_motion, result_motion) = motion_of(&program, &adapted)
        .map_err(|e| explain_adapt(e, &program, scene_path, &scene.file))?;
    crate::demo_csv::write_trajectory(out, &out_rows(&program, &rows))
        .map_err(|e| write_error(out, &e))?;
    let report = adapted.report();
    println!(
        "wrote {}: {} rows{}; {} of {} frames moved{}",
        out.display(),
        rows.len(),
        options
            .rate
            .map_or(String::new(), |r| format!(" at {r} Hz")),
        report.moved_frames,
        program.frames().len(),
        if report.squashed_transfers > 0 {
            format!(
                "; warning: {} transfer(s) squashed (objects closer than their hulls)",
                report.squashed_transfers
            )
        } else {
            String::new()
        }
    );
    if report.limited_windows > 0 {
        println!(
            "  warning: {} transfer(s) lack the room to spread their correction within the speed bound (the objects turned too far for the demonstrated motion); check the peaks below",
            report.limited_windows
        );
    }
    for line in motion_lines(&demo_motion, &result_motion) {
        println!("  {line}");
    }
    Ok(())
}

/// `teachonce inspect`.
pub fn inspect_command(
    program_path: &Path,
    scenes: &[PathBuf],
    config: &AdaptConfig,
    json: bool,
) -> CliResult<()> {
    let program = load_program(program_path)?;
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
        let scene = read_new_scene(path, &program)?;
        let adapted = adapt_to(&program, &scene, config)?;
        let (_, result) = motion_of(&program, &adapted)
            .map_err(|e| explain_adapt(e, &program, path, &scene.file))?;
        adaptations.push((path.clone(), adapted.report(), result));
    }
    if json {
        let value = serde_json::json!({
            "program": program_path.display().to_string(),
            "samples": program.samples().len(),
            "duration_s": program.duration(),
            "has_gripper": program.has_gripper(),
            "frames": frames.iter().enumerate().map(|(i, f)| serde_json::json!({
                "index": i, "name": f.name.as_str(), "kind": f.kind.as_str(),
                "position": f.pose.position, "orientation_wxyz": f.pose.orientation,
                "radius": f.radius, "d_max": f.d_max, "d_blend": f.d_blend,
            })).collect::<Vec<_>>(),
            "segments": program.segments().iter().enumerate().map(|(k, s)| {
                let (kind, from, to) = match s.kind {
                    SegmentKind::Object { frame } => ("object", frame, frame),
                    SegmentKind::Transfer { from, to } => ("transfer", from, to),
                };
                serde_json::json!({"index": k, "kind": kind, "from_frame": from, "to_frame": to,
                    "first_sample": s.first, "last_sample": s.last,
                    "blend_samples": (s.first..=s.last).filter(|&j| program.samples().get(j as usize).is_some_and(|x| x.blend_frame != NO_FRAME)).count()})
            }).collect::<Vec<_>>(),
            "bytes": {"file": file_bytes, "ram_used": ram, "per_sample": BYTES_PER_SAMPLE,
                      "per_frame": BYTES_PER_FRAME, "per_segment": BYTES_PER_SEGMENT, "overhead": PROGRAM_OVERHEAD},
            "demonstration_motion": demo_motion,
            "adaptations": adaptations.iter().map(|(p, r, m)| serde_json::json!({
                "scene": p.display().to_string(), "moved_frames": r.moved_frames,
                "squashed_transfers": r.squashed_transfers, "motion": m, "ratio": m.ratio_to(&demo_motion),
            })).collect::<Vec<_>>(),
        });
        println!(
            "{}",
            serde_json::to_string_pretty(&value).map_err(CliError::from_display)?
        );
        return Ok(());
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
        "bytes: file {file_bytes}; core RAM in use {ram} = {} samples x {BYTES_PER_SAMPLE} + {} frames x {BYTES_PER_FRAME} + {} segments x {BYTES_PER_SEGMENT} + {PROGRAM_OVERHEAD}",
        program.samples().len(),
        frames.len(),
        program.segments().len()
    );
    println!("demonstration motion: peak speed {:.3} m/s, angular {:.3} rad/s, acceleration {:.3} m/s^2, angular {:.3} rad/s^2", demo_motion.peak_speed, demo_motion.peak_angular_speed, demo_motion.peak_acceleration, demo_motion.peak_angular_acceleration);
    for (path, report, motion) in &adaptations {
        println!(
            "adapted to {} ({} frames moved):",
            path.display(),
            report.moved_frames
        );
        for line in motion_lines(&demo_motion, motion) {
            println!("  {line}");
        }
    }
    Ok(())
}
