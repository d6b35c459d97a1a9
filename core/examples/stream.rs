//! Streams an adapted program as a 1 kHz control loop would: the loop's own clock
//! (here simulated, in microseconds) gives the time of every tick, the core gives the
//! setpoint. Prints a few setpoints, the largest step between ticks and the time a
//! tick takes on this machine.
//! `cargo run --release -p teachonce-core --example stream`

mod demo;

use std::time::{Duration, Instant};

use teachonce_core::{adapt, AdaptConfig, Cursor, Error, Pose};

/// Control period: 1 kHz.
const PERIOD_US: u64 = 1_000;

fn main() -> Result<(), Error> {
    let program = demo::learned()?;
    // The arm starts 10 cm to the side of the demonstrated start.
    let start = Pose {
        position: [0.3, -0.1, 0.4],
        orientation: demo::DOWN,
    };
    let adapted = adapt(&program, &start, &[demo::cup(0.1)], &AdaptConfig::default())?;

    let mut cursor = Cursor::default();
    let mut clock_us: u64 = 0; // the caller's clock
    let end_us = (f64::from(program.duration()) * 1e6) as u64;
    let (mut ticks, mut slowest, mut largest_step) = (0u32, Duration::ZERO, 0.0f32);
    let mut previous: Option<[f32; 3]> = None;
    let mut next_print_us = 0;
    while clock_us <= end_us {
        let t = clock_us as f32 * 1e-6;
        let began = Instant::now();
        let setpoint = adapted.setpoint_at(&mut cursor, t)?;
        slowest = slowest.max(began.elapsed());
        // Here a controller sends setpoint.pose and setpoint.gripper to the arm.
        let p = setpoint.pose.position;
        if let Some(q) = previous {
            let step = (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f32>().sqrt();
            largest_step = largest_step.max(step);
        }
        previous = Some(p);
        if clock_us >= next_print_us {
            next_print_us += 250_000;
            println!(
                "t {t:.3} s: position {p:.3?}, gripper {:.3} m, segment {}",
                setpoint.gripper, setpoint.segment
            );
        }
        ticks += 1;
        clock_us += PERIOD_US;
    }
    println!(
        "{ticks} ticks at 1 kHz; largest step {:.2} mm ({:.3} m/s); slowest tick {:?}",
        largest_step * 1e3,
        largest_step / (PERIOD_US as f32 * 1e-6),
        slowest
    );
    Ok(())
}
