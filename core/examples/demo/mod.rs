//! The scene the examples share: a demonstration built in code (1.5 s at 100 Hz, the
//! tool pointing down goes from above the table to a cup and closes the gripper on
//! it), the cup at a chosen offset along `y`, and the program learned from them.

use teachonce_core::{learn, DemoSample, Error, LearnConfig, Pose, Program, SceneObject};

/// The tool pointing down (a half turn about `x`).
pub const DOWN: [f32; 4] = [0.0, 1.0, 0.0, 0.0];

/// The capacities of the examples' programs: 256 samples, 4 frames, 8 segments.
pub type DemoProgram = Program<256, 4, 8>;

/// The demonstration: a straight reach from (0.3, 0, 0.4) to the cup's grasp at
/// (0.6, 0, 0.05), closing the gripper in the last tenth.
pub fn demonstration() -> [DemoSample; 150] {
    core::array::from_fn(|j| {
        let s = j as f32 / 149.0;
        DemoSample {
            t: j as f32 * 0.01,
            pose: Pose {
                position: [0.3 + 0.3 * s, 0.0, 0.4 - 0.35 * s],
                orientation: DOWN,
            },
            gripper: if s < 0.9 { 0.08 } else { 0.02 },
        }
    })
}

/// The cup, `y` metres to the side of where it was demonstrated.
pub fn cup(y: f32) -> SceneObject {
    SceneObject {
        name: "cup".try_into().expect("at most NAME_CAPACITY bytes"),
        kind: "cup".try_into().expect("at most NAME_CAPACITY bytes"),
        pose: Pose {
            position: [0.6, y, 0.05],
            orientation: [1.0, 0.0, 0.0, 0.0],
        },
        radius: 0.04,
        d_max: None,
        d_blend: None,
    }
}

/// The program learned from [`demonstration`] with the cup where it was demonstrated.
pub fn learned() -> Result<DemoProgram, Error> {
    let mut program = DemoProgram::new();
    learn(
        &demonstration(),
        &[cup(0.0)],
        &LearnConfig::default(),
        &mut program,
    )?;
    Ok(program)
}
