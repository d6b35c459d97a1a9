//! Host (x86-64) side of the performance budget.
//!
//! * `teachonce-perf check`: runs the device workload (`teachonce-perf-scenario::run`)
//!   and prints exactly the lines the Cortex-M4F firmware prints, for
//!   `qemu_count.py` to compare, then the `WIRE` line (the bytes of the program's
//!   compact encoding, which it round-trips); under callgrind (`callgrind.py`) the inclusive
//!   counts of the `measured_*` wrappers are the x86-64 instruction counts.
//! * `teachonce-perf scale N M`: the scaling workload for `scaling.py`: an
//!   `N`-sample demonstration over `M - 1` objects, `learn`, `adapt` to two moved
//!   scenes, 100 ticks each, through the same wrappers.
//! * `teachonce-perf timescale`: the device workload's program adapted to its first
//!   moved scene and streamed to its end at 1 kHz, unscaled (`measured_tick`) and
//!   time-scaled (`measured_scaled_tick`) within its own peaks and within half its
//!   own speed and acceleration, and within its own peaks capped by a real arm's
//!   Cartesian limits, jerk included (`timescale own`, `timescale half`, `timescale
//!   capped V A W ALPHA J AJ`: one of them);
//!   callgrind's inclusive counts over the calls give the instructions per tick
//!   (BENCHMARKS.md, "Time scaling").

use std::process::ExitCode;

use teachonce_core::{
    Cursor, DemoSample, Program, ScaleStatus, SceneObject, TimeLimits, TimeScaleError, TimeScaler,
    LOOKAHEAD,
};
use teachonce_perf_scenario as scenario;
use teachonce_perf_scenario::{
    measured_adapt, measured_learn, measured_scaled_tick, measured_tick, scale_error, NoMarkers,
    RunError, GROUPS, SEGMENTS, TICKS_PER_GROUP, TICK_DT,
};

fn check() -> Result<(), RunError> {
    let mut demo = Box::new([scenario::ZERO_SAMPLE; scenario::SAMPLES]);
    let mut program = Box::new(scenario::DeviceProgram::new());
    let mut out = String::new();
    let result = scenario::run::<NoMarkers, String>(&mut out, &mut demo, &mut program);
    print!("{out}");
    result?;
    // What an upload of the workload's program sends (its compact encoding), here
    // rather than in the firmware, whose flash figure would then count the encoder;
    // the program is the device's bit for bit (the setpoints and checksum compared).
    let mut bytes = vec![0; program.compact_len()?];
    program.encode_compact(&mut bytes)?;
    let mut decoded = Box::new(scenario::DeviceProgram::new());
    decoded.decode_compact(&bytes)?;
    assert!(
        *decoded == *program,
        "the compact encoding did not round-trip"
    );
    println!(
        "WIRE bytes={} samples={}",
        bytes.len(),
        program.samples().len()
    );
    Ok(())
}

fn scale<const N: usize, const M: usize>() -> Result<(), RunError> {
    let k = M - 1;
    let objects: Vec<SceneObject> = (0..k).map(|i| scenario::object(i, k, 0)).collect();
    let demo: Vec<DemoSample> = (0..N)
        .map(|j| scenario::demo_sample(j, N, &objects))
        .collect();
    let mut program: Box<Program<N, M, SEGMENTS>> = Box::new(Program::new());
    measured_learn(&demo, &objects, &mut program)?;
    let duration = program.duration();
    let mut fnv = scenario::Fnv::default();
    let mut ticks = 0usize;
    for scene in 1..=2u32 {
        let moved: Vec<SceneObject> = (0..k).map(|i| scenario::object(i, k, scene)).collect();
        let adapted = measured_adapt(
            &program,
            &scenario::start(scene),
            &moved,
            &Default::default(),
        )?;
        let mut cursor = Cursor::default();
        for t in 0..GROUPS * TICKS_PER_GROUP {
            let time = scenario::tick_time(t, TICKS_PER_GROUP, GROUPS, duration);
            if t % TICKS_PER_GROUP == 0 {
                adapted.setpoint_at(&mut cursor, time - TICK_DT)?;
            }
            fnv.setpoint(&measured_tick(&adapted, &mut cursor, time)?);
            ticks += 1;
        }
    }
    println!(
        "SCALE n={N} m={M} segments={} adapts=2 ticks={ticks} checksum={:08x}",
        program.segments().len(),
        fnv.0
    );
    Ok(())
}

fn timescale(only: Option<&str>, caps: Option<[f32; 6]>) -> Result<(), RunError> {
    const RATE: f32 = 1000.0;
    let k = scenario::FRAMES - 1;
    let objects: Vec<SceneObject> = (0..k).map(|i| scenario::object(i, k, 0)).collect();
    let n = scenario::SAMPLES;
    let demo: Vec<DemoSample> = (0..n)
        .map(|j| scenario::demo_sample(j, n, &objects))
        .collect();
    let mut program = Box::new(scenario::DeviceProgram::new());
    measured_learn(&demo, &objects, &mut program)?;
    let moved: Vec<SceneObject> = (0..k).map(|i| scenario::object(i, k, 1)).collect();
    let adapted = measured_adapt(&program, &scenario::start(1), &moved, &Default::default())?;
    let mut cursor = Cursor::default();
    let ticks = adapted.resample_len(RATE)?;
    let mut fnv = scenario::Fnv::default();
    for t in 0..ticks {
        let time = (program.samples()[0].sample.t + t as f32 / RATE).min(program.duration());
        fnv.setpoint(&measured_tick(&adapted, &mut cursor, time)?);
    }
    println!("UNSCALED ticks={ticks} checksum={:08x}", fnv.0);
    let scale = |e: TimeScaleError| RunError::Core(scale_error(e));
    let own = TimeLimits::from_demonstration(&*program, RATE).map_err(scale)?;
    let half = TimeLimits {
        max_speed: own.max_speed * 0.5,
        max_acceleration: own.max_acceleration * 0.5,
        ..own
    };
    // A real arm's Cartesian limits as caps, jerk included (a Franka Panda's:
    // `timescale capped 1.7 13 2.5 25 6500 12500`): the jerk filter's share.
    let capped = caps.map(|c| own.capped_by(&scenario::cartesian(c)));
    let streams = [("own", Some(own)), ("half", Some(half)), ("capped", capped)];
    for (label, limits) in streams.into_iter().filter_map(|(l, s)| Some((l, s?))) {
        if only.is_some_and(|o| o != label) {
            continue;
        }
        let mut scaler = TimeScaler::<LOOKAHEAD>::new(&limits, RATE).map_err(scale)?;
        scaler
            .prime(&*program, adapted.adaptation())
            .map_err(scale)?;
        let (mut ticks, mut slowed) = (0usize, 0usize);
        let mut fnv = scenario::Fnv::default();
        loop {
            let tick = measured_scaled_tick(&mut scaler, &*program, adapted.adaptation())
                .map_err(scale)?;
            fnv.setpoint(&tick.setpoint);
            ticks += 1;
            slowed += usize::from(tick.status == ScaleStatus::Slowed);
            if tick.status == ScaleStatus::Finished {
                break;
            }
        }
        let width = scaler.filter().width();
        println!(
            "SCALED {label} ticks={ticks} slowed={slowed} filter={width} checksum={:08x}",
            fnv.0
        );
    }
    Ok(())
}

macro_rules! dispatch {
    ($n:expr, $m:expr; $(($N:literal, $M:literal)),* $(,)?) => {
        match ($n, $m) {
            $(($N, $M) => Some(scale::<$N, $M>()),)*
            _ => None,
        }
    };
}

fn scale_command(n: &str, m: &str) -> Option<Result<(), RunError>> {
    let (n, m): (usize, usize) = (n.parse().ok()?, m.parse().ok()?);
    dispatch!(n, m;
        (500, 2), (500, 4), (500, 8), (500, 16),
        (1000, 2), (1000, 4), (1000, 8), (1000, 16),
        (2000, 2), (2000, 4), (2000, 8), (2000, 16),
        (4000, 2), (4000, 4), (4000, 8), (4000, 16),
        (8000, 2), (8000, 4), (8000, 8), (8000, 16),
        (16000, 2), (16000, 4), (16000, 8), (16000, 16),
    )
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>()
        .as_slice()
    {
        ["check"] => check(),
        ["timescale"] => timescale(None, None),
        ["timescale", "capped", caps @ ..] => {
            match caps
                .iter()
                .map(|c| c.parse::<f32>())
                .collect::<Result<Vec<_>, _>>()
            {
                Ok(c) if c.len() == 6 => timescale(Some("capped"), <[f32; 6]>::try_from(c).ok()),
                _ => {
                    eprintln!("teachonce-perf: timescale capped V A W ALPHA J AJ: six limits (m/s, m/s^2, rad/s, rad/s^2, m/s^3, rad/s^3)");
                    return ExitCode::from(2);
                }
            }
        }
        ["timescale", only] => timescale(Some(only), None),
        ["scale", n, m] => match scale_command(n, m) {
            Some(r) => r,
            None => {
                eprintln!(
                    "teachonce-perf: no instance for n={n} m={m}; n in 500,1000,2000,4000,8000,16000, m in 2,4,8,16"
                );
                return ExitCode::from(2);
            }
        },
        _ => {
            eprintln!(
                "usage: teachonce-perf check | teachonce-perf scale N M | teachonce-perf timescale [own|half|capped V A W ALPHA J AJ]"
            );
            return ExitCode::from(2);
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("teachonce-perf: {e:?}");
            ExitCode::FAILURE
        }
    }
}
