//! Learns a program from one demonstration (`demo::learned`: one call of `learn`)
//! and prints what learning found: the frames with their thresholds and the
//! segments.
//! `cargo run --release -p teachonce-core --example learn`

mod demo;

use teachonce_core::{Error, SegmentKind, BYTES_PER_SAMPLE};

fn main() -> Result<(), Error> {
    let program = demo::learned()?;
    println!(
        "{} samples over {:.2} s, peak speed {:.3} m/s; program {} bytes of RAM ({} per sample)",
        program.samples().len(),
        program.duration(),
        program.demo_motion().peak_speed,
        size_of_val(&program),
        BYTES_PER_SAMPLE
    );
    for (i, f) in program.frames().iter().enumerate() {
        println!(
            "frame {i} {:<6} at {:.3?}: d_max {:.3} m, d_blend {:.3} m",
            f.name.as_str(),
            f.pose.position,
            f.d_max,
            f.d_blend
        );
    }
    for (k, seg) in program.segments().iter().enumerate() {
        let what = match seg.kind {
            SegmentKind::Object { frame } => format!("with frame {frame}"),
            SegmentKind::Transfer { from, to } => format!("transfer {from} -> {to}"),
        };
        println!("segment {k}: samples {}..={} {what}", seg.first, seg.last);
    }
    Ok(())
}
