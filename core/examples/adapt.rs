//! Adapts a learned program to a new scene (the cup moved, the arm starts elsewhere)
//! with both transfer models and prints where each segment now goes.
//! `cargo run --release -p teachonce-core --example adapt`

mod demo;

use teachonce_core::{adapt, AdaptConfig, Error, Pose, TransferModel};

fn main() -> Result<(), Error> {
    let program = demo::learned()?;
    // The arm starts 10 cm to the side of the demonstrated start.
    let start = Pose {
        position: [0.3, -0.1, 0.4],
        orientation: demo::DOWN,
    };
    let objects = [demo::cup(0.1)];
    println!("the cup moved 0.1 m along y, the start -0.1 m");
    for transfer in [TransferModel::TwoFrame, TransferModel::Stretch] {
        let config = AdaptConfig {
            transfer,
            ..AdaptConfig::default()
        };
        let adapted = adapt(&program, &start, &objects, &config)?;
        println!("{transfer:?}: {:?}", adapted.report());
        for (k, seg) in program.segments().iter().enumerate() {
            let first = adapted.sample(seg.first as usize)?;
            let last = adapted.sample(seg.last as usize)?;
            let shift = |j: u32, p: &Pose| {
                let demonstrated = &program.samples()[j as usize].sample.pose;
                core::array::from_fn::<f32, 3, _>(|i| p.position[i] - demonstrated.position[i])
            };
            println!(
                "  segment {k}: first sample moved {:.3?}, last {:.3?}",
                shift(seg.first, &first.pose),
                shift(seg.last, &last.pose)
            );
        }
        let mut at_100_hz = vec![adapted.sample(0)?; adapted.resample_len(100.0)?];
        let n = adapted.resample_into(100.0, &mut at_100_hz)?;
        println!("  resampled at 100 Hz: {n} setpoints");
    }
    Ok(())
}
