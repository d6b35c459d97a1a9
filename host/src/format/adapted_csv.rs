//! The adapted trajectory CSV that `adapt` and `run` write:
//! `t,x,y,z,qw,qx,qy,qz[,gripper],segment`, read back by the demonstration reader.

use std::io;
use std::path::Path;

use crate::atomic::write_atomic;
use crate::format::demo_csv::{pose_csv, PoseCsvRow};

/// One sample of an adapted trajectory, as produced by the core (f32).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutRow {
    /// Time, seconds.
    pub t: f32,
    /// Tool position, metres.
    pub position: [f32; 3],
    /// Tool orientation, unit quaternion `[w, x, y, z]`.
    pub orientation_wxyz: [f32; 4],
    /// Gripper opening, metres, when the program has a gripper.
    pub gripper: Option<f32>,
    /// Index of the segment this sample belongs to.
    pub segment: u32,
}

/// Formats rows as CSV: header `t,x,y,z,qw,qx,qy,qz[,gripper],segment`.
///
/// The `gripper` column is present if any row has a gripper value; rows
/// without one get an empty field (read back as `None`). Numbers keep every bit.
/// Non-finite values would be printed as `NaN`/`inf`, which
/// [`read_demo`](crate::format::demo_csv::read_demo) refuses; [`write_trajectory`]
/// rejects them.
pub fn format_trajectory(rows: &[OutRow]) -> String {
    pose_csv(
        rows.iter().map(|r| PoseCsvRow {
            t: r.t,
            position: r.position,
            orientation_wxyz: r.orientation_wxyz,
            gripper: r.gripper,
            segment: Some(r.segment),
        }),
        rows.iter().any(|r| r.gripper.is_some()),
        true,
    )
}

/// Writes [`format_trajectory`] output atomically. Refuses rows with
/// non-finite values (the file could not be read back) without touching
/// `path`.
pub fn write_trajectory(path: &Path, rows: &[OutRow]) -> io::Result<()> {
    for (i, r) in rows.iter().enumerate() {
        let named = [
            ("t", r.t),
            ("x", r.position[0]),
            ("y", r.position[1]),
            ("z", r.position[2]),
            ("qw", r.orientation_wxyz[0]),
            ("qx", r.orientation_wxyz[1]),
            ("qy", r.orientation_wxyz[2]),
            ("qz", r.orientation_wxyz[3]),
            ("gripper", r.gripper.unwrap_or(0.0)),
        ];
        if let Some((col, v)) = named.iter().find(|(_, v)| !v.is_finite()) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "{}: trajectory row {} (segment {}): {col} is {v}; fix: this is a bug in the computation that produced it, nothing was written",
                    path.display(),
                    i + 1,
                    r.segment
                ),
            ));
        }
    }
    write_atomic(path, format_trajectory(rows).as_bytes())
}
