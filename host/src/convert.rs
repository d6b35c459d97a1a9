//! Between the host's f64 file types and the core's f32 types.

use std::marker::PhantomData;
use std::path::Path;

use teachonce_core::{DemoSample, Name, Pose, SceneObject};

use crate::error::{CliError, CliResult};
use crate::format::demo_csv::Demo;
use crate::format::scene::{ObjectF64, PoseF64, SceneFile};

/// Bytes a core [`Name`] (an object's name or kind) holds: its capacity, from the type.
pub const MAX_NAME_BYTES: usize = capacity_of(PhantomData::<Name>);

const fn capacity_of<const N: usize>(_: PhantomData<heapless::String<N, u8>>) -> usize {
    N
}

/// f64 pose of a file to the core's f32 pose.
pub fn pose_f32(p: &PoseF64) -> Pose {
    Pose {
        position: p.position.map(|v| v as f32),
        orientation: p.orientation_wxyz.map(|v| v as f32),
    }
}

/// The core's pose back to the file form.
pub fn pose_f64(p: &Pose) -> PoseF64 {
    PoseF64 {
        position: p.position.map(f64::from),
        orientation_wxyz: p.orientation.map(f64::from),
    }
}

/// Demonstration rows as core samples (a missing gripper is 0).
pub fn demo_samples(demo: &Demo) -> Vec<DemoSample> {
    demo.rows
        .iter()
        .map(|r| DemoSample {
            t: r.t as f32,
            pose: Pose {
                position: r.position.map(|v| v as f32),
                orientation: r.orientation_wxyz.map(|v| v as f32),
            },
            gripper: r.gripper.unwrap_or(0.0) as f32,
        })
        .collect()
}

fn name(file: &Path, field: &str, text: &str) -> CliResult<Name> {
    Name::try_from(text).map_err(|_| {
        CliError(format!(
            "{}: {field}: `{text}` is longer than {MAX_NAME_BYTES} bytes; fix: use a shorter name",
            file.display()
        ))
    })
}

/// Scene objects as core objects.
pub fn scene_objects(file: &Path, scene: &SceneFile) -> CliResult<Vec<SceneObject>> {
    scene
        .objects
        .iter()
        .enumerate()
        .map(|(i, o): (usize, &ObjectF64)| {
            Ok(SceneObject {
                name: name(file, &format!("objects[{i}].name"), &o.name)?,
                kind: name(file, &format!("objects[{i}].kind"), &o.kind)?,
                pose: pose_f32(&o.pose),
                radius: o.radius as f32,
                d_max: o.d_max.map(|v| v as f32),
                d_blend: o.d_blend.map(|v| v as f32),
            })
        })
        .collect()
}
