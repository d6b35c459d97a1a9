//! `teachonce robots`: the built-in robot profiles, their limits and sources.

use crate::error::CliResult;
use crate::robot::{profiles, DEFAULT_LIMIT_SCALE};

/// Arguments of `teachonce robots`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Print one JSON array instead of the text.
    #[arg(long)]
    pub json: bool,
}

/// `teachonce robots`.
pub fn run(args: &Args) -> CliResult<()> {
    let all = profiles();
    if args.json {
        let value: Vec<_> = all
            .iter()
            .map(|p| {
                let c = &p.cartesian;
                serde_json::json!({
                    "name": p.name,
                    "description": p.description,
                    "cartesian": {
                        "max_speed": c.max_speed, "max_acceleration": c.max_acceleration,
                        "max_jerk": c.max_jerk, "max_angular_speed": c.max_angular_speed,
                        "max_angular_acceleration": c.max_angular_acceleration,
                        "max_angular_jerk": c.max_angular_jerk,
                    },
                    "joints": p.joints.iter().map(|j| serde_json::json!({
                        "lower": j.lower, "upper": j.upper, "velocity": j.velocity,
                        "acceleration": j.acceleration, "jerk": j.jerk,
                    })).collect::<Vec<_>>(),
                    "rest": p.rest,
                    "tool_yaw_rad": p.tool_yaw,
                    "tool_z_m": p.tool_z,
                    "sources": p.sources,
                })
            })
            .collect();
        return super::print_json(&value);
    }
    for p in &all {
        let c = &p.cartesian;
        println!("{}: {}", p.name, p.description);
        println!(
            "  Cartesian: {} m/s, {} m/s^2, {} m/s^3; {} rad/s, {} rad/s^2, {} rad/s^3 (planned within x{DEFAULT_LIMIT_SCALE}, --limit-scale)",
            c.max_speed, c.max_acceleration, c.max_jerk, c.max_angular_speed, c.max_angular_acceleration, c.max_angular_jerk
        );
        for (i, j) in p.joints.iter().enumerate() {
            println!(
                "  joint {}: {:.4}..{:.4} rad, {:.3} rad/s, {} rad/s^2, {} rad/s^3",
                i + 1,
                j.lower,
                j.upper,
                j.velocity,
                j.acceleration,
                j.jerk
            );
        }
        println!(
            "  tool: the flange turned by {:.4} rad about z, then {} m along z",
            p.tool_yaw, p.tool_z
        );
        println!("  sources: {}", p.sources);
    }
    Ok(())
}
