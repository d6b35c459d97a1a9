//! The timeline JSON of `teachonce run --timeline`: `[{"t": seconds, "scene": <scene
//! JSON>}, ...]`, each entry the complete scene from its time of the run on; the
//! first at `t = 0` (the scene the run starts in), the times increasing.

use std::path::Path;

use serde::Deserialize;

use super::scene::{parse_scene, SceneFile};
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

/// Reads and checks the timeline at `path`.
pub fn read_timeline(path: &Path) -> CliResult<Vec<TimedScene>> {
    let file = path.display();
    let text = std::fs::read_to_string(path).map_err(|e| CliError(format!("{file}: {e}")))?;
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
