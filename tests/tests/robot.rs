//! A real arm (issue 17): the quickstart's scenes adapted for a Franka Panda
//! (`adapt --robot panda --rate 1000`) stay within the Panda's Cartesian limits as
//! its controller measures them (1 ms finite differences of consecutive commands);
//! `check --robot panda` passes, and its joint angles, put through a forward
//! kinematics written here from the published DH table (not the host's), give the
//! setpoints back and stay within the joint limits at 1 ms; an object out of reach
//! is refused with one line.

use std::fs;
use std::path::Path;
use std::process::Command;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use teachonce_tests::binary::teachonce_bin;

/// Franka Panda, the FCI documentation's "Robot and interface specifications":
/// modified DH `(a_(i-1), d_i, alpha_(i-1))` of joints 1..7, then the flange.
const PANDA_DH: [(f64, f64, f64); 8] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
    (0.0, 0.107, 0.0),
];
/// Joint ranges (rad), velocity, acceleration, jerk limits of the Panda (FCI).
const PANDA_Q: [(f64, f64); 7] = [
    (-2.8973, 2.8973),
    (-1.7628, 1.7628),
    (-2.8973, 2.8973),
    (-3.0718, -0.0698),
    (-2.8973, 2.8973),
    (-0.0175, 3.7525),
    (-2.8973, 2.8973),
];
const PANDA_DQ: [f64; 7] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
const PANDA_DDQ: [f64; 7] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
const PANDA_DDDQ: [f64; 7] = [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0];
/// Cartesian: m/s, m/s^2, m/s^3, rad/s, rad/s^2, rad/s^3 (libfranka rate_limiting.h).
const PANDA_CARTESIAN: [f64; 6] = [1.7, 13.0, 6500.0, 2.5, 25.0, 12500.0];

/// The Franka Hand's TCP from the joint angles: Craig's convention, each link
/// `RotX(alpha) TransX(a) RotZ(q) TransZ(d)`, then the hand (-45 degrees about z,
/// 0.1034 m along z).
fn panda_tcp(q: &[f64]) -> Isometry3<f64> {
    let mut pose = Isometry3::identity();
    for (i, &(a, d, alpha)) in PANDA_DH.iter().enumerate() {
        let theta = q.get(i).copied().unwrap_or(0.0);
        pose *= UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
        pose *= Translation3::new(a, 0.0, 0.0);
        pose *= UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
        pose *= Translation3::new(0.0, 0.0, d);
    }
    pose * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_4)
        * Translation3::new(0.0, 0.0, 0.1034)
}

fn rows(path: &Path) -> Vec<Vec<f64>> {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|f| f.parse().unwrap_or_else(|e| panic!("`{f}`: {e}")))
                .collect()
        })
        .collect()
}

fn teachonce(args: &[&str]) -> std::process::Output {
    Command::new(teachonce_bin())
        .args(args)
        .output()
        .expect("cannot start teachonce")
}

fn pose_of(row: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(row[1], row[2], row[3]),
        UnitQuaternion::from_quaternion(Quaternion::new(row[4], row[5], row[6], row[7])),
    )
}

/// Largest `k`-th finite difference of `series`, `h` apart.
fn peak_difference(series: &[f64], k: usize, h: f64) -> f64 {
    let mut d = series.to_vec();
    for _ in 0..k {
        d = d.windows(2).map(|w| (w[1] - w[0]) / h).collect();
    }
    d.iter().fold(0.0, |m, v| m.max(v.abs()))
}

#[test]
fn the_quickstart_scenes_pass_the_panda_check_and_its_limits() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path();
    let demo = teachonce(&["demo", "--out", out.to_str().expect("utf-8")]);
    assert!(demo.status.success(), "{demo:?}");
    let program = out.join("pick-place.teach");
    let h = 1e-3;
    let mut scenes = 0;
    for scene in [
        "scene.json",
        "scene-moved.json",
        "scene-cube-turned.json",
        "scene-robot-moved.json",
        "scene-swapped-sides.json",
    ] {
        let scene_path = out.join(scene);
        let (adapted, joints) = (
            out.join(format!("{scene}.csv")),
            out.join(format!("{scene}.joints.csv")),
        );
        let p = program.to_str().expect("utf-8");
        let s = scene_path.to_str().expect("utf-8");
        let a = teachonce(&[
            "adapt",
            p,
            "--scene",
            s,
            "--robot",
            "panda",
            "--rate",
            "1000",
            "-o",
            adapted.to_str().expect("utf-8"),
        ]);
        assert!(
            a.status.success(),
            "adapt {scene}: {}",
            String::from_utf8_lossy(&a.stderr)
        );
        let c = teachonce(&[
            "check",
            p,
            "--scene",
            s,
            "--robot",
            "panda",
            "--joints-out",
            joints.to_str().expect("utf-8"),
        ]);
        assert!(
            c.status.success(),
            "check {scene}: {}",
            String::from_utf8_lossy(&c.stderr)
        );
        let setpoints = rows(&adapted);
        let q = rows(&joints);
        assert_eq!(
            setpoints.len(),
            q.len(),
            "{scene}: one joint row per setpoint"
        );
        // The Cartesian limits as the FCI computes them from consecutive commands.
        let poses: Vec<Isometry3<f64>> = setpoints.iter().map(|r| pose_of(r)).collect();
        let v: Vec<Vector3<f64>> = poses
            .windows(2)
            .map(|w| (w[1].translation.vector - w[0].translation.vector) / h)
            .collect();
        let w: Vec<Vector3<f64>> = poses
            .windows(2)
            .map(|w| (w[1].rotation * w[0].rotation.inverse()).scaled_axis() / h)
            .collect();
        for (what, series, limits) in [
            ("linear", &v, &PANDA_CARTESIAN[..3]),
            ("angular", &w, &PANDA_CARTESIAN[3..]),
        ] {
            let mut d = series.clone();
            for (order, &limit) in limits.iter().enumerate() {
                let peak = d.iter().fold(0.0f64, |m, x| m.max(x.norm()));
                assert!(
                    peak <= limit,
                    "{scene}: {what} order {}: {peak} above {limit}",
                    order + 1
                );
                d = d.windows(2).map(|w| (w[1] - w[0]) / h).collect();
            }
        }
        // The joints through the published kinematics give the setpoints back.
        for (k, (sp, joints)) in poses.iter().zip(&q).enumerate() {
            assert!(
                (setpoints[k][0] - joints[0]).abs() < 1e-6,
                "{scene}: row {k}: times differ"
            );
            let tcp = panda_tcp(&joints[1..]);
            let distance = (tcp.translation.vector - sp.translation.vector).norm();
            let angle = (tcp.rotation * sp.rotation.inverse()).angle();
            assert!(
                distance < 1e-3 && angle < 0.01,
                "{scene}: row {k}: {distance} m, {angle} rad off"
            );
        }
        // Within the joint limits at 1 ms.
        for j in 0..7 {
            let series: Vec<f64> = q.iter().map(|r| r[j + 1]).collect();
            let (lo, hi) = PANDA_Q[j];
            assert!(
                series.iter().all(|&x| x >= lo && x <= hi),
                "{scene}: joint {} leaves its range",
                j + 1
            );
            for (k, limit) in [(1, PANDA_DQ[j]), (2, PANDA_DDQ[j]), (3, PANDA_DDDQ[j])] {
                let peak = peak_difference(&series, k, h);
                assert!(
                    peak <= limit,
                    "{scene}: joint {} order {k}: {peak} above {limit}",
                    j + 1
                );
            }
        }
        scenes += 1;
    }
    assert_eq!(scenes, 5);
}

#[test]
fn an_object_out_of_the_panda_reach_is_refused_with_one_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path();
    let demo = teachonce(&["demo", "--out", out.to_str().expect("utf-8")]);
    assert!(demo.status.success(), "{demo:?}");
    // The pad 1.3 m from the base.
    let text = fs::read_to_string(out.join("scene-moved.json")).expect("scene");
    let mut scene: serde_json::Value = serde_json::from_str(&text).expect("json");
    scene["objects"][1]["position"] = serde_json::json!([1.3, 0.0, 0.005]);
    let far = out.join("far.json");
    fs::write(&far, scene.to_string()).expect("write");
    let p = out.join("pick-place.teach");
    let joints = out.join("far.joints.csv");
    let c = teachonce(&[
        "check",
        p.to_str().expect("utf-8"),
        "--scene",
        far.to_str().expect("utf-8"),
        "--robot",
        "panda",
        "--joints-out",
        joints.to_str().expect("utf-8"),
    ]);
    assert_eq!(c.status.code(), Some(1), "{c:?}");
    let stderr = String::from_utf8_lossy(&c.stderr);
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(
        lines[0].contains("out of the panda arm's reach") && lines[0].contains("fix:"),
        "{stderr}"
    );
    assert!(!joints.exists(), "a failed check writes no joints");
    // adapt --robot refuses it too, writing nothing.
    let csv = out.join("far.csv");
    let a = teachonce(&[
        "adapt",
        p.to_str().expect("utf-8"),
        "--scene",
        far.to_str().expect("utf-8"),
        "--robot",
        "panda",
        "--rate",
        "1000",
        "-o",
        csv.to_str().expect("utf-8"),
    ]);
    assert_eq!(a.status.code(), Some(1), "{a:?}");
    assert!(!csv.exists(), "nothing written");
}
