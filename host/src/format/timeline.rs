//! The timeline JSON of `teachonce run --timeline`: `[{"t": seconds, "scene": <scene
//! JSON>}, ...]`, each entry the complete scene from its time of the run on; the
//! first at `t = 0` (the scene the run starts in), the times increasing.

use std::path::Path;

use serde::Deserialize;

use super::demo_csv::{read_text, TextError};
use super::scene::{parse_scene, SceneFile, MAX_SCENE_FILE_BYTES};
use crate::error::{CliError, CliResult};

/// One entry: the scene from `t` (seconds of the run) on.
#[derive(Clone, Debug)]
pub struct TimedScene {
    /// Seconds of the run.
    pub t: f64,
    /// The complete scene.
    pub scene: SceneFile,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEntry {
    t: f64,
    scene: serde_json::Value,
}

/// The largest timeline file read: a scene at t = 0 and at most
/// [`teachonce_core::wire::MAX_TIMED_SCENES`] after it, each at most a scene file's
/// bound.
pub const MAX_TIMELINE_FILE_BYTES: u64 =
    (1 + teachonce_core::wire::MAX_TIMED_SCENES as u64) * MAX_SCENE_FILE_BYTES;

/// Reads and checks the timeline at `path`.
pub fn read_timeline(path: &Path) -> CliResult<Vec<TimedScene>> {
    let file = path.display();
    let text = read_text(path, MAX_TIMELINE_FILE_BYTES).map_err(|e| {
        CliError(match e {
            TextError::TooLarge { len } => format!(
                "{file}: at least {len} bytes, more than any timeline ({MAX_TIMELINE_FILE_BYTES} bytes); fix: give the timeline JSON file"
            ),
            TextError::Io(e) => format!("{file}: cannot read: {e}; fix: check the path and the permissions"),
            TextError::NotUtf8 { line, column } => {
                format!("{file}:{line}:{column}: text is not valid UTF-8; fix: save the file as UTF-8")
            }
        })
    })?;
    let raw: Vec<RawEntry> = serde_json::from_str(&text).map_err(|e| {
        CliError(format!(
            "{file}: {e}; fix: write a list of {{\"t\": seconds, \"scene\": {{...}}}}"
        ))
    })?;
    let mut out: Vec<TimedScene> = Vec::with_capacity(raw.len());
    for (i, entry) in raw.into_iter().enumerate() {
        let last = out.last().map(|e| e.t);
        let ordered = match last {
            None => entry.t == 0.0,
            Some(last) => entry.t.is_finite() && entry.t > last,
        };
        if !ordered {
            let want = match last {
                None => "the first entry is the scene at the start: t = 0".to_string(),
                Some(last) => format!("times increase: after {last} s"),
            };
            return Err(CliError(format!(
                "{file}: [{i}].t = {}: {want}; fix: sort the entries by time",
                entry.t
            )));
        }
        let name = format!("{file} [{i}].scene");
        let scene = parse_scene(&name, &entry.scene.to_string()).map_err(CliError::from_display)?;
        out.push(TimedScene { t: entry.t, scene });
    }
    if out.is_empty() {
        return Err(CliError(format!(
            "{file}: no entries; fix: give at least the scene at t = 0"
        )));
    }
    Ok(out)
}
