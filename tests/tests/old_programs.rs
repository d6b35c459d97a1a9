//! Program files of the previous format (version 2, postcard samples) still read:
//! `tests/programs/pushing-u01_d01.main-v2.teach` was written by main at e7e46d9
//! (`teachonce learn ../shared/data/rail/PUSHING/u01_d01.csv --scene
//! ../shared/data/rail/PUSHING/u01_d01.scene.json`), and
//! `pushing-u01_d01.main-v2.to-u01_d02.csv` is that build's `teachonce adapt
//! --no-time-scaling` of it to the scene of u01_d02 (one row per stored sample, so
//! that the rows compare one to one; time scaling moves a row along the path by as
//! much as its timing changes). This build reads the file (quantising its samples onto
//! the compact encoding's grids), adapts it and a fresh version 3 learn of the same
//! recording to within the grids' bounds of what main wrote, and encodes it within
//! the budget of 20 bytes per sample.

use std::path::{Path, PathBuf};
use std::process::Command;

use teachonce::format::program_file::{compact_bytes, load_program, read_program_bytes};
use teachonce_tests::binary::teachonce_bin;
use teachonce_tests::{angle_between, v64};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("programs")
        .join(name)
}

fn rail(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/rail/PUSHING")
        .join(name)
}

fn teachonce(args: &[&Path]) {
    let out = Command::new(teachonce_bin())
        .args(args)
        .output()
        .expect("cannot start teachonce");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Rows of an adapted CSV (`t,x,y,z,qw,qx,qy,qz,segment`).
fn rows(path: &Path) -> Vec<Vec<f32>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// Largest time, position and angle differences between two adapted CSVs with the
/// same rows and segments.
fn worst(a: &Path, b: &Path) -> (f64, f64, f64) {
    let (a, b) = (rows(a), rows(b));
    assert_eq!(a.len(), b.len());
    let mut w = (0.0f64, 0.0f64, 0.0f64);
    for (r, s) in a.iter().zip(&b) {
        assert_eq!(r[8], s[8], "segment");
        w.0 = w.0.max((f64::from(r[0]) - f64::from(s[0])).abs());
        w.1 =
            w.1.max((v64([r[1], r[2], r[3]]) - v64([s[1], s[2], s[3]])).norm());
        w.2 = w.2.max(angle_between(
            [r[4], r[5], r[6], r[7]],
            [s[4], s[5], s[6], s[7]],
        ));
    }
    w
}

#[test]
fn a_version_2_file_of_main_reads_adapts_and_encodes_within_the_bounds() {
    if !rail("u01_d02.scene.json").exists() {
        eprintln!("skipped: ../shared/data/rail not present");
        return;
    }
    let old = fixture("pushing-u01_d01.main-v2.teach");
    let (version, _, _) = read_program_bytes(&old).unwrap();
    assert_eq!(version, 2);
    let program = load_program(&old).unwrap();
    let bytes = compact_bytes(&*program).unwrap();
    let per_sample = bytes.len() as f64 / program.samples().len() as f64;
    assert!(per_sample <= 20.0, "{per_sample} bytes per sample");

    let dir = tempfile::tempdir().unwrap();
    let from_old = dir.path().join("old.csv");
    let new = dir.path().join("new.teach");
    let from_new = dir.path().join("new.csv");
    let scene = rail("u01_d02.scene.json");
    teachonce(&[
        Path::new("adapt"),
        &old,
        Path::new("--scene"),
        &scene,
        Path::new("--no-time-scaling"),
        Path::new("-o"),
        &from_old,
    ]);
    teachonce(&[
        Path::new("learn"),
        &rail("u01_d01.csv"),
        Path::new("--scene"),
        &rail("u01_d01.scene.json"),
        Path::new("-o"),
        &new,
    ]);
    assert_eq!(read_program_bytes(&new).unwrap().0, 3);
    teachonce(&[
        Path::new("adapt"),
        &new,
        Path::new("--scene"),
        &scene,
        Path::new("--no-time-scaling"),
        Path::new("-o"),
        &from_new,
    ]);
    let main = fixture("pushing-u01_d01.main-v2.to-u01_d02.csv");
    for (what, path) in [
        ("version 2 file", &from_old),
        ("version 3 learn", &from_new),
    ] {
        let (dt, dp, da) = worst(path, &main);
        eprintln!("{what} against main: time {dt:.3e} s, position {dp:.3e} m, angle {da:.3e} rad");
        // The grids' bounds (4.8e-7 s, 6.6e-6 m, 6.7e-6 rad) through the maps.
        assert!(dt <= 1e-6 && dp <= 2e-5 && da <= 2e-5, "{what}");
    }
}
