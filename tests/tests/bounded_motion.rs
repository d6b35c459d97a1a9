//! Bounded motion: with the default settings, adapting the bundled pick-and-place to
//! a scene where the cube turned by 1 rad keeps the peak linear and angular tool
//! speed within 2x the demonstrated peaks; the paper's own settings (narrow blend
//! band, stretched transfer) do not (method notes, "What a physics check showed").

use std::path::Path;

use teachonce::convert::{pose_f32, scene_objects};
use teachonce::generate::pick_place::PickPlace;
use teachonce::pipeline::{learn_parsed, motion_of, setpoints, LearnOptions};
use teachonce_core::{adapt, AdaptConfig, MotionStats};

fn yaw_wxyz(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Ratios (adapted / demonstrated) of the peaks for the `cube-turned` scene.
fn ratios(config: &AdaptConfig) -> MotionStats {
    let generator = PickPlace::default();
    let scene = generator.scene();
    let here = Path::new("generated");
    let learned = learn_parsed(
        &generator.demonstration(),
        here,
        &scene,
        here,
        &LearnOptions::default(),
    )
    .expect("the bundled demonstration learns");
    let (_, turned) = generator
        .new_scenes()
        .into_iter()
        .find(|(name, _)| name == "cube-turned")
        .expect("the generator has a cube-turned scene");
    // The scene is what the test claims: only the cube turned, by ~1 rad about vertical.
    let turn = yaw_wxyz(turned.objects[0].pose.orientation_wxyz)
        - yaw_wxyz(scene.objects[0].pose.orientation_wxyz);
    assert!((turn - 1.0).abs() < 1e-6, "cube turned by {turn} rad");
    assert_eq!(
        turned.objects[0].pose.position,
        scene.objects[0].pose.position
    );
    assert_eq!(turned.objects[1].pose, scene.objects[1].pose);

    let objects = scene_objects(here, &turned).expect("valid objects");
    let start = pose_f32(
        turned
            .start
            .as_ref()
            .or(scene.start.as_ref())
            .expect("a start pose"),
    );
    let adapted = adapt(&learned.program, &start, &objects, config).expect("adapts");
    // The path's own speeds: at the demonstrated timing (time scaling would hide them).
    let rows = setpoints(&adapted, None, None).expect("samples");
    let (demo, result) = motion_of(&learned.program, &rows);
    assert!(
        demo.peak_speed > 0.1 && demo.peak_angular_speed > 0.1,
        "{demo:?}"
    );
    result.ratio_to(&demo)
}

#[test]
fn default_settings_keep_peak_speeds_within_twice_the_demonstration() {
    let r = ratios(&AdaptConfig::default());
    assert!(r.peak_speed <= 2.0, "linear speed ratio {}", r.peak_speed);
    // The velocity stays continuous where a transfer window meets an object's rigid
    // map (measured x1.03; a position weight without the time ramps gave x8.1).
    assert!(
        r.peak_acceleration <= 2.0,
        "acceleration ratio {}",
        r.peak_acceleration
    );
    assert!(
        r.peak_angular_speed <= 2.0,
        "angular speed ratio {}",
        r.peak_angular_speed
    );
    // The turn has to happen somewhere: the angular peak does grow.
    assert!(
        r.peak_angular_speed > 1.05,
        "angular speed ratio {}",
        r.peak_angular_speed
    );
}

#[test]
fn paper_settings_spike_at_the_blend_band() {
    let r = ratios(&AdaptConfig::PAPER);
    assert!(r.peak_speed > 4.0, "linear speed ratio {}", r.peak_speed);
    assert!(
        r.peak_angular_speed > 10.0,
        "angular speed ratio {}",
        r.peak_angular_speed
    );
}
