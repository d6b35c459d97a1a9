//! Core errors explained in one line that names the file, the line or field,
//! and the fix; and the labels of frames and segments those lines and `inspect` use.

use std::path::Path;

use teachonce_core::{Error, Frame, PoseFault, SegmentKind};

use crate::error::CliError;
use crate::format::demo_csv::Demo;
use crate::format::program_file::HostProgram;
use crate::format::scene::{field_location, SceneField, SceneFile};

/// A short human name of frame `i` of a program.
pub fn frame_label(frames: &[Frame], i: usize) -> String {
    match frames.get(i) {
        Some(f) if i == 0 => format!("f_0 (start, {})", f.name),
        Some(f) => format!("f_{i} ({} `{}`)", f.kind, f.name),
        None => format!("f_{i}"),
    }
}

/// The kind of a segment in words.
pub fn segment_label(frames: &[Frame], kind: &SegmentKind) -> String {
    match kind {
        SegmentKind::Object { frame } => {
            format!("object {}", frame_label(frames, usize::from(*frame)))
        }
        SegmentKind::Transfer { from, to } => format!(
            "transfer {} -> {}",
            frame_label(frames, usize::from(*from)),
            frame_label(frames, usize::from(*to))
        ),
    }
}

/// `FILE:LINE:COLUMN` of `field` in the scene file, or `FILE` when it cannot be located.
fn scene_at(scene_path: &Path, field: SceneField) -> String {
    match field_location(scene_path, field) {
        Some((line, column)) => format!("{}:{line}:{column}", scene_path.display()),
        None => scene_path.display().to_string(),
    }
}

/// The scene field, the problem and the fix for a pose the core refused.
fn pose_fault(fault: PoseFault) -> (&'static str, &'static str, &'static str) {
    match fault {
        PoseFault::NotUnit => (
            "orientation_wxyz",
            "not a unit quaternion once stored as 32-bit float",
            "normalise the quaternion (w, x, y, z)",
        ),
        PoseFault::OutOfRange => (
            "position",
            "a coordinate is more than 10 km from the robot base",
            "give positions in metres in the robot base frame",
        ),
        _ => ("position", "a value is not finite", "repair the value"),
    }
}

/// Explains a core error raised while learning from `demo_path` + `scene_path`.
pub fn explain_learn(
    err: Error,
    demo_path: &Path,
    demo: &Demo,
    scene_path: &Path,
    scene: &SceneFile,
) -> CliError {
    let d = demo_path.display();
    let s = scene_path.display();
    let line = |j: usize| demo.rows.get(j).map_or(0, |r| r.line);
    let object = |frame: usize| {
        frame
            .checked_sub(1)
            .and_then(|k| scene.objects.get(k))
            .map_or_else(
                || "the start (first sample)".to_string(),
                |o| format!("objects[{}] `{}`", frame - 1, o.name),
            )
    };
    CliError(match err {
        Error::TooManySamples { capacity } => format!(
            "{d}:{}: {} samples exceed the program capacity of {capacity} (this line holds sample {}); fix: downsample the recording (e.g. keep every second row)",
            line(capacity),
            demo.rows.len(),
            capacity + 1
        ),
        Error::TooManyFrames { capacity } => format!(
            "{}: {} objects exceed the capacity of {} objects; fix: remove objects the task does not use",
            scene_at(scene_path, SceneField::Object(capacity.saturating_sub(1), "name")),
            scene.objects.len(),
            capacity.saturating_sub(1)
        ),
        Error::TooManySegments { capacity } => format!(
            "{d}: the demonstration splits into more than {capacity} segments; fix: smooth the recording or set a larger --d-max"
        ),
        Error::TimeNotIncreasing { sample } => format!(
            "{d}:{}: time is not after the previous sample's once stored as 32-bit float; fix: samples must be at least 0.1 ms apart",
            line(sample)
        ),
        Error::TimeStepOutOfRange { sample, step } => format!(
            "{d}:{}: {step} s after the previous sample, outside {} to {} s; fix: check the time column's unit (seconds) and the recorder's clock",
            line(sample),
            teachonce_core::method::learn::MIN_SAMPLE_STEP,
            teachonce_core::method::learn::MAX_SAMPLE_STEP
        ),
        Error::BadTime { sample } | Error::BadToolValue { sample } => {
            format!("{d}:{}: value is not finite; fix: repair the row", line(sample))
        }
        Error::BadSamplePose { sample, fault } => {
            let (_, what, fix) = pose_fault(fault);
            format!("{d}:{}: {what}; fix: {fix}", line(sample))
        }
        Error::BadObjectPose { object: k, fault } => {
            let (field, what, fix) = pose_fault(fault);
            format!("{}: objects[{k}].{field}: {what}; fix: {fix}", scene_at(scene_path, SceneField::Object(k, field)))
        }
        Error::CoincidentFrames { a, b } => format!(
            "{}: {} and {} are at the same position; fix: give every object its own position (the start is the demonstration's first sample)",
            match a.max(b).checked_sub(1) {
                Some(k) => scene_at(scene_path, SceneField::Object(k, "position")),
                None => s.to_string(),
            },
            object(a),
            object(b)
        ),
        Error::BadThreshold { frame } => format!(
            "{s}: {}: radius, d_max or d_blend is negative, or d_blend < d_max; fix: check the values (metres)",
            object(frame)
        ),
        Error::ZeroThreshold { frame } => format!(
            "{s}: {}: d_max comes out as 0 (all radii are 0); fix: give objects a `radius` or pass --d-max",
            object(frame)
        ),
        Error::BadDistance { sample, frame } => format!(
            "{d}:{}: the distance to {} is not finite; fix: check the row",
            line(sample),
            object(frame)
        ),
        other => format!("{d}: cannot learn: {other}"),
    })
}

/// Explains a core error raised while adapting `program` to the scene in `scene_path`.
pub fn explain_adapt(
    err: Error,
    program: &HostProgram,
    scene_path: &Path,
    scene: &SceneFile,
) -> CliError {
    let s = scene_path.display();
    let frames = program.frames();
    CliError(match err {
        Error::MissingObject { frame } => {
            let f = frames.get(frame);
            format!(
                "{}: objects: no object of kind `{}` for {}; fix: add an object with \"kind\": \"{}\" (and \"name\": \"{}\" to match by name)",
                scene_at(scene_path, SceneField::Objects),
                f.map_or("?", |f| f.kind.as_str()),
                frame_label(frames, frame),
                f.map_or("?", |f| f.kind.as_str()),
                f.map_or("?", |f| f.name.as_str()),
            )
        }
        Error::UnknownObjectKind { object } => {
            let mut kinds: Vec<&str> = frames.iter().skip(1).map(|f| f.kind.as_str()).collect();
            kinds.sort_unstable();
            kinds.dedup();
            format!(
                "{}: objects[{object}].kind: `{}` is not a kind this program uses ({}); fix: remove the object or correct its kind",
                scene_at(scene_path, SceneField::Object(object, "kind")),
                scene.objects.get(object).map_or("?", |o| o.kind.as_str()),
                kinds.join(", ")
            )
        }
        Error::BadObjectPose { object, fault } => {
            let (field, what, fix) = pose_fault(fault);
            format!("{}: objects[{object}].{field}: {what}; fix: {fix}", scene_at(scene_path, SceneField::Object(object, field)))
        }
        Error::BadStartPose { fault } => {
            let (field, what, fix) = pose_fault(fault);
            format!("{}: start.{field}: {what}; fix: {fix}", scene_at(scene_path, SceneField::Start(field)))
        }
        Error::CoincidentFrames { a, b } => format!(
            "{s}: {} and {} are at the same position, so the transfer between them has no direction; fix: move one of them",
            frame_label(frames, a),
            frame_label(frames, b)
        ),
        Error::BadRate => "--rate: must be a positive number of Hz; fix: e.g. --rate 1000".to_string(),
        other => format!("{s}: cannot adapt: {other}"),
    })
}
