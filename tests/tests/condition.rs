//! Conditioning of recorded demonstrations (`teachonce_core::condition`): the
//! deviation bound on random noisy paths with repeats and on every RAIL file,
//! repeats removed, gripper switches kept, clock errors naming the sample, clean
//! paths left alone, and a conditioned RAIL demonstration playable on the device
//! with its default limits and reproducing itself bit for bit in its own scene.

use std::path::{Path, PathBuf};

use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use teachonce::convert::{demo_samples, scene_objects};
use teachonce::format::demo_csv::read_demo;
use teachonce::format::scene::read_scene;
use teachonce_core::device::limits::check_trajectory;
use teachonce_core::device::TickMonitor;
use teachonce_core::wire::Limits;
use teachonce_core::{
    adapt, condition, AdaptConfig, ConditionConfig, ConditionReport, Cursor, DemoSample, Error,
    LearnConfig, MotionMeter, MotionStats, Pose, Program, SceneObject,
};
use teachonce_tests::{
    angle_between, boxed, distance, q32, sample, setpoint_bits, stored_bits, uq, v64,
};

/// Slack for `f32` rounding when the bound is checked in `f64`: positions (< 2 m)
/// carry about 1e-7 m of rounding, quaternion components about 6e-8.
const POSITION_SLACK: f64 = 1e-6;
const ANGLE_SLACK: f64 = 1e-6;
/// Two `f32` spacings of a time `t`: the rounding of a time shift computed in `f32`.
fn time_slack(t: f32) -> f64 {
    2.0 * f64::from(t.abs().max(1.0)) * f64::from(f32::EPSILON)
}

/// Checks a conditioning result against the recording it came from: the kept
/// samples are the first, the last and every one that differs from its predecessor
/// (all of them without merging), in order, within the tolerances of their recorded
/// poses, with their gripper bits, and at their recorded times or at most one
/// recorder step earlier; times strictly increase; first and last samples
/// unchanged; the report tells the truth.
fn check_conditioned(
    recorded: &[DemoSample],
    conditioned: &[DemoSample],
    report: &ConditionReport,
    config: &ConditionConfig,
) {
    let n = recorded.len();
    let kept: Vec<&DemoSample> = recorded
        .iter()
        .enumerate()
        .filter(|&(j, r)| {
            let repeat = j > 0
                && recorded[j - 1].pose == r.pose
                && recorded[j - 1].gripper.to_bits() == r.gripper.to_bits();
            !config.merge_repeats || !repeat || j + 1 == n
        })
        .map(|(_, r)| r)
        .collect();
    assert_eq!(report.samples_in as usize, n);
    assert_eq!(report.samples_out as usize, conditioned.len());
    assert_eq!(conditioned.len(), kept.len(), "wrong samples merged");
    assert_eq!(report.merged as usize, n - conditioned.len());
    assert_eq!(
        conditioned.first(),
        recorded.first(),
        "first sample changed"
    );
    assert_eq!(conditioned.last(), recorded.last(), "last sample changed");
    let step = f64::from(recorded[n - 1].t - recorded[0].t) / (n.max(2) - 1) as f64;
    let (mut worst_position, mut worst_angle, mut worst_shift) = (0.0f64, 0.0f64, 0.0f64);
    for (k, (c, r)) in conditioned.iter().zip(&kept).enumerate() {
        assert_eq!(c.gripper.to_bits(), r.gripper.to_bits(), "sample {k}");
        let d = distance(c.pose.position, r.pose.position);
        let a = angle_between(c.pose.orientation, r.pose.orientation);
        let shift = f64::from(r.t) - f64::from(c.t);
        assert!(
            d <= f64::from(config.position_tolerance) + POSITION_SLACK,
            "sample {k}: moved {d} m, tolerance {}",
            config.position_tolerance
        );
        assert!(
            a <= f64::from(config.orientation_tolerance) + ANGLE_SLACK,
            "sample {k}: turned {a} rad, tolerance {}",
            config.orientation_tolerance
        );
        assert!(
            (0.0..=step + time_slack(r.t)).contains(&shift),
            "sample {k}: time moved by {shift} s (recorder step {step} s)"
        );
        worst_position = worst_position.max(d);
        worst_angle = worst_angle.max(a);
        worst_shift = worst_shift.max(shift);
    }
    for (k, pair) in conditioned.windows(2).enumerate() {
        assert!(pair[0].t < pair[1].t, "times not increasing at {}", k + 1);
    }
    let close =
        |reported: f32, measured: f64, slack: f64| (f64::from(reported) - measured).abs() <= slack;
    assert!(
        close(
            report.max_position_deviation,
            worst_position,
            POSITION_SLACK
        ) && close(report.max_orientation_deviation, worst_angle, ANGLE_SLACK)
            && close(
                report.max_time_shift,
                worst_shift,
                time_slack(recorded[n - 1].t)
            ),
        "report {report:?}, measured {worst_position} m, {worst_angle} rad, {worst_shift} s"
    );
}

/// A noisy recording with held samples: a smooth path (quadratic plus a sine,
/// turning about a fixed axis), noise of `noise_m` metres and `noise_rad` radians,
/// every sample held (a copy of the previous one) with probability `hold`, and the
/// gripper switching between 0.08 and 0.0 at the given samples.
#[derive(Clone, Debug)]
struct Noisy {
    /// Time of the first sample, seconds.
    t0: f64,
    n: usize,
    seed: u64,
    noise_m: f64,
    noise_rad: f64,
    hold: f64,
    switches: Vec<usize>,
}

fn noisy_recording(spec: &Noisy) -> Vec<DemoSample> {
    let u = |j: usize, c: u64| teachonce_tests::unit_random(spec.seed ^ c, j as u64) - 0.5;
    let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
    let q0 = UnitQuaternion::from_euler_angles(3.0, 0.2, -0.4);
    let mut out: Vec<DemoSample> = Vec::with_capacity(spec.n);
    let mut gripper = 0.08f32;
    for j in 0..spec.n {
        let t = j as f64 * 0.01;
        if spec.switches.contains(&j) {
            gripper = if gripper > 0.0 { 0.0 } else { 0.08 };
        }
        let held = j > 0 && (u(j, 7) + 0.5) < spec.hold;
        let pose = match out.last() {
            Some(prev) if held => prev.pose,
            _ => {
                let p = Vector3::new(
                    0.4 + 0.2 * t - 0.05 * t * t + 0.03 * (3.0 * t).sin() + spec.noise_m * u(j, 1),
                    -0.2 + 0.1 * t + spec.noise_m * u(j, 2),
                    0.3 - 0.02 * t * t + spec.noise_m * u(j, 3),
                );
                let wobble = Vector3::new(u(j, 4), u(j, 5), u(j, 6)) * spec.noise_rad;
                let q = UnitQuaternion::from_scaled_axis(wobble)
                    * UnitQuaternion::from_scaled_axis(axis * (0.4 * t))
                    * q0;
                Pose {
                    position: [p.x as f32, p.y as f32, p.z as f32],
                    orientation: q32(&q),
                }
            }
        };
        out.push(DemoSample {
            t: (spec.t0 + t) as f32,
            pose,
            gripper,
        });
    }
    out
}

fn arb_noisy() -> impl Strategy<Value = Noisy> {
    (
        prop_oneof![Just(0.0), 0.0f64..10_000.0],
        2usize..300,
        any::<u64>(),
        0.0f64..0.004,
        0.0f64..0.03,
        0.0f64..0.8,
        prop::collection::vec(0usize..300, 0..5),
    )
        .prop_map(|(t0, n, seed, noise_m, noise_rad, hold, switches)| Noisy {
            t0,
            n,
            seed,
            noise_m,
            noise_rad,
            hold,
            switches,
        })
}

fn arb_config() -> impl Strategy<Value = ConditionConfig> {
    (
        any::<bool>(),
        0.0f32..0.005,
        0.0f32..0.05,
        0u8..=32,
        any::<bool>(),
    )
        .prop_map(
            |(
                merge_repeats,
                position_tolerance,
                orientation_tolerance,
                iterations,
                retime_held,
            )| {
                ConditionConfig {
                    merge_repeats,
                    position_tolerance,
                    orientation_tolerance,
                    iterations,
                    retime_held,
                    ..ConditionConfig::default()
                }
            },
        )
}

/// The gripper's switches as (time bits, new value bits).
fn switches(samples: &[DemoSample]) -> Vec<(u32, u32)> {
    samples
        .windows(2)
        .filter(|p| p[0].gripper != p[1].gripper)
        .map(|p| (p[1].t.to_bits(), p[1].gripper.to_bits()))
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1500))]

    #[test]
    fn conditioning_stays_within_its_bound(spec in arb_noisy(), config in arb_config()) {
        let recorded = noisy_recording(&spec);
        let mut demo = recorded.clone();
        let report = condition(&mut demo, &config).unwrap();
        let conditioned = &demo[..report.samples_out as usize];
        check_conditioned(&recorded, conditioned, &report, &config);
        prop_assert_eq!(switches(conditioned), switches(&recorded));
    }

    /// A duplicate or backward time anywhere is refused, naming that sample.
    #[test]
    fn clock_faults_name_the_sample(spec in arb_noisy(), place in 0.0f64..1.0, back in 0.0f32..0.05) {
        let mut demo = noisy_recording(&spec);
        let at = 1 + (place * (demo.len() - 1) as f64) as usize;
        demo[at].t = demo[at - 1].t - back;
        let result = condition(&mut demo, &ConditionConfig::default());
        prop_assert_eq!(result, Err(Error::TimeNotIncreasing { sample: at }));
    }
}

#[test]
fn a_clean_path_moves_less_than_the_bound_and_a_straight_one_not_at_all() {
    let config = ConditionConfig::default();
    let clean = Noisy {
        t0: 0.0,
        n: 400,
        seed: 1,
        noise_m: 0.0,
        noise_rad: 0.0,
        hold: 0.0,
        switches: vec![],
    };
    let recorded = noisy_recording(&clean);
    let mut demo = recorded.clone();
    let report = condition(&mut demo, &config).unwrap();
    check_conditioned(
        &recorded,
        &demo[..report.samples_out as usize],
        &report,
        &config,
    );
    assert_eq!(report.merged, 0);

    // Constant velocity and turn rate: the chord at each sample is the sample.
    let straight: Vec<DemoSample> = (0..200)
        .map(|j| {
            let s = j as f64 * 0.01;
            let q = UnitQuaternion::from_scaled_axis(Vector3::z() * (0.5 * s));
            sample(s as f32, [(0.3 + 0.2 * s) as f32, 0.1, 0.4], q32(&q), 0.0)
        })
        .collect();
    let mut demo = straight.clone();
    let report = condition(&mut demo, &config).unwrap();
    assert_eq!(report.merged, 0);
    assert!(report.max_position_deviation < 1e-6, "{report:?}");
    assert!(report.max_orientation_deviation < 1e-4, "{report:?}");
}

#[test]
fn disabled_leaves_the_recording_as_it_is_and_still_checks_the_clock() {
    let spec = Noisy {
        t0: 0.0,
        n: 120,
        seed: 9,
        noise_m: 0.002,
        noise_rad: 0.01,
        hold: 0.6,
        switches: vec![40],
    };
    let recorded = noisy_recording(&spec);
    let mut demo = recorded.clone();
    // A 0.5 s hole in the clock after sample 60.
    for s in &mut demo[60..] {
        s.t += 0.5;
    }
    let moved = demo.clone();
    let report = condition(&mut demo, &ConditionConfig::DISABLED).unwrap();
    assert_eq!(demo, moved);
    assert_eq!((report.samples_out, report.merged), (120, 0));
    assert_eq!((report.gaps, report.longest_step_at), (1, 60));
    assert!((report.longest_step - 0.51).abs() < 1e-4, "{report:?}");
}

#[test]
fn bad_settings_are_named() {
    let mut demo = noisy_recording(&Noisy {
        t0: 0.0,
        n: 10,
        seed: 2,
        noise_m: 0.0,
        noise_rad: 0.0,
        hold: 0.0,
        switches: vec![],
    });
    let cases = [
        (
            ConditionConfig {
                position_tolerance: -1.0,
                ..ConditionConfig::default()
            },
            "position_tolerance",
        ),
        (
            ConditionConfig {
                orientation_tolerance: f32::NAN,
                ..ConditionConfig::default()
            },
            "orientation_tolerance",
        ),
        (
            ConditionConfig {
                iterations: 33,
                ..ConditionConfig::default()
            },
            "iterations",
        ),
        (
            ConditionConfig {
                max_gap: 0.0,
                ..ConditionConfig::default()
            },
            "max_gap",
        ),
        (
            ConditionConfig {
                min_step: -1e-3,
                ..ConditionConfig::default()
            },
            "min_step",
        ),
    ];
    for (config, setting) in cases {
        assert_eq!(
            condition(&mut demo, &config),
            Err(Error::BadConditionConfig { setting })
        );
    }
}

// ---------------------------------------------------------------------------
// RAIL

fn rail_files() -> Option<Vec<PathBuf>> {
    let dir = match std::env::var_os("TEACHONCE_RAIL_DIR") {
        Some(d) => PathBuf::from(d),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/rail"),
    };
    if !dir.is_dir() {
        eprintln!(
            "SKIPPED: RAIL data set {} not found (set TEACHONCE_RAIL_DIR)",
            dir.display()
        );
        return None;
    }
    let mut files = Vec::new();
    for task in ["REACHING", "PUSHING"] {
        for entry in std::fs::read_dir(dir.join(task)).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|x| x == "csv") {
                files.push(path);
            }
        }
    }
    files.sort();
    assert!(!files.is_empty());
    Some(files)
}

type RailProgram = Program<2048, 4, 16>;

/// Peaks at the samples, at every tick of a `rate_hz` resample, and at a
/// `rate_hz` resample with velocities over `window` ticks (the device's tick
/// monitor: a meter per phase of the window).
struct Peaks {
    samples: MotionStats,
    ticks: MotionStats,
    windowed: MotionStats,
}

fn peaks(
    demo: &[DemoSample],
    objects: &[SceneObject],
    program: &RailProgram,
    rate_hz: f32,
) -> (Peaks, bool) {
    let mut at_samples = MotionMeter::new();
    for s in demo {
        at_samples.push(s.t, &s.pose);
    }
    let start = program.frames()[0].pose;
    let n = demo.len();
    let period = program.duration() / (n - 1) as f32;
    let window = TickMonitor::window_for(period, rate_hz);
    let mut monitor = TickMonitor::new(1.0 / rate_hz, window);
    let mut ticks = MotionMeter::new();
    let mut phases = vec![MotionMeter::new(); window];
    let adapted = adapt(program, &start, objects, &AdaptConfig::default()).unwrap();
    let mut cursor = Cursor::default();
    let limits = Limits::default();
    let mut accepted = true;
    let t0 = demo[0].t;
    let ticks_total = (program.duration() * rate_hz) as usize;
    for k in 0..=ticks_total {
        let t = t0 + k as f32 / rate_hz;
        let sp = adapted.setpoint_at(&mut cursor, t).unwrap();
        ticks.push(t, &sp.pose);
        phases[k % window].push(t, &sp.pose);
        accepted &= monitor.check(&sp, &limits).is_ok();
    }
    let pre = check_trajectory(program, &adapted.into_adaptation(), &limits, t0).unwrap();
    let windowed = phases
        .iter()
        .map(MotionMeter::stats)
        .fold(MotionStats::default(), |a, b| MotionStats {
            peak_speed: a.peak_speed.max(b.peak_speed),
            peak_angular_speed: a.peak_angular_speed.max(b.peak_angular_speed),
            peak_acceleration: a.peak_acceleration.max(b.peak_acceleration),
            peak_angular_acceleration: a.peak_angular_acceleration.max(b.peak_angular_acceleration),
        });
    (
        Peaks {
            samples: at_samples.stats(),
            ticks: ticks.stats(),
            windowed,
        },
        accepted && pre.is_ok(),
    )
}

fn load_rail(csv: &Path) -> (Vec<DemoSample>, Vec<SceneObject>) {
    let demo = read_demo(csv).unwrap();
    let scene_path = csv.with_extension("scene.json");
    let scene = read_scene(&scene_path).unwrap();
    let objects = scene_objects(&scene_path, &scene).unwrap();
    (demo_samples(&demo), objects)
}

fn learned(demo: &[DemoSample], objects: &[SceneObject]) -> Box<RailProgram> {
    let mut program = boxed::<2048, 4, 16>();
    teachonce_core::learn(demo, objects, &LearnConfig::default(), &mut program).unwrap();
    program
}

/// Median and maximum of one figure over the files.
fn spread(values: impl Iterator<Item = f32>) -> (f32, f32) {
    let mut v: Vec<f32> = values.collect();
    v.sort_by(f32::total_cmp);
    (v[v.len() / 2], v[v.len() - 1])
}

/// Every RAIL demonstration: the bound holds, repeats go, and the conditioned
/// demonstration, learned, reproduces itself bit for bit in its own scene and
/// passes the device's default limits (pre-check and 1 kHz tick monitor). Prints
/// the peaks before and after (`--nocapture`).
#[test]
fn every_rail_demonstration_conditions_within_its_bound_and_plays_on_the_device() {
    let Some(files) = rail_files() else {
        return;
    };
    let config = ConditionConfig::default();
    let rate = 1000.0;
    let mut raw_refused = 0;
    let mut reports = Vec::new();
    let mut before = Vec::new();
    let mut after = Vec::new();
    for csv in &files {
        let (recorded, objects) = load_rail(csv);
        let mut demo = recorded.clone();
        let report = condition(&mut demo, &config).unwrap();
        demo.truncate(report.samples_out as usize);
        check_conditioned(&recorded, &demo, &report, &config);
        assert!(report.merged > 0, "{}: no repeats found", csv.display());
        assert_eq!(report.gaps, 0, "{}: {report:?}", csv.display());

        let raw_program = learned(&recorded, &objects);
        let (raw_peaks, raw_ok) = peaks(&recorded, &objects, &raw_program, rate);
        raw_refused += usize::from(!raw_ok);

        let program = learned(&demo, &objects);
        // Its own scene: the start is the first sample (never moved; on the compact
        // encoding's grid, as the program's start frame) and the objects.
        let adapted = adapt(
            &program,
            &program.frames()[0].pose,
            &objects,
            &AdaptConfig::default(),
        )
        .unwrap();
        for (j, stored) in program.samples().iter().enumerate() {
            let sp = adapted.sample(j).unwrap();
            assert_eq!(
                setpoint_bits(&sp),
                stored_bits(stored),
                "{}: sample {j} not reproduced bit for bit",
                csv.display()
            );
        }
        let (conditioned_peaks, ok) = peaks(&demo, &objects, &program, rate);
        assert!(
            ok,
            "{}: refused by the device's default limits after conditioning",
            csv.display()
        );
        reports.push(report);
        before.push(raw_peaks);
        after.push(conditioned_peaks);
    }
    let total =
        |f: fn(&ConditionReport) -> u32| reports.iter().map(|r| u64::from(f(r))).sum::<u64>();
    let worst = |f: fn(&ConditionReport) -> f32| spread(reports.iter().map(f)).1;
    eprintln!(
        "{} RAIL files: merged {} of {} samples; max deviation {:.3} mm, {:.4} rad; max time shift {:.1} ms; device refuses {raw_refused} recorded, 0 conditioned",
        files.len(),
        total(|r| r.merged),
        total(|r| r.samples_in),
        worst(|r| r.max_position_deviation) * 1e3,
        worst(|r| r.max_orientation_deviation),
        worst(|r| r.max_time_shift) * 1e3,
    );
    type Figure = (&'static str, fn(&Peaks) -> f32);
    let figures: [Figure; 12] = [
        ("speed at the samples, m/s", |p| p.samples.peak_speed),
        ("acceleration at the samples, m/s2", |p| {
            p.samples.peak_acceleration
        }),
        ("angular speed at the samples, rad/s", |p| {
            p.samples.peak_angular_speed
        }),
        ("angular acceleration at the samples, rad/s2", |p| {
            p.samples.peak_angular_acceleration
        }),
        ("speed at 1 kHz, m/s", |p| p.ticks.peak_speed),
        ("acceleration at 1 kHz (1 tick), m/s2", |p| {
            p.ticks.peak_acceleration
        }),
        ("angular speed at 1 kHz, rad/s", |p| {
            p.ticks.peak_angular_speed
        }),
        ("angular acceleration at 1 kHz (1 tick), rad/s2", |p| {
            p.ticks.peak_angular_acceleration
        }),
        ("speed at 1 kHz (device window), m/s", |p| {
            p.windowed.peak_speed
        }),
        ("acceleration at 1 kHz (device window), m/s2", |p| {
            p.windowed.peak_acceleration
        }),
        ("angular speed at 1 kHz (device window), rad/s", |p| {
            p.windowed.peak_angular_speed
        }),
        (
            "angular acceleration at 1 kHz (device window), rad/s2",
            |p| p.windowed.peak_angular_acceleration,
        ),
    ];
    eprintln!("peak per file, median / max over the files: recorded -> conditioned");
    for (label, figure) in figures {
        let (m0, x0) = spread(before.iter().map(figure));
        let (m1, x1) = spread(after.iter().map(figure));
        eprintln!("  {label:<55} {m0:9.2} / {x0:9.2} -> {m1:7.2} / {x1:7.2}");
    }
}

/// A dense recording (1 kHz, curved, turning, a gripper switch): thinned to samples
/// at least `min_step` apart, except a gripper switch and the last sample; first and
/// last kept bit for bit, the switch at its time; every recorded sample within the
/// tolerances of the chord through the recorded kept samples, so within twice
/// them of the stored path; with `min_step` 0 nothing is thinned.
#[test]
fn a_dense_recording_is_thinned_within_the_tolerances() {
    let config = ConditionConfig::default();
    let switch_at = 1234;
    let recorded: Vec<DemoSample> = (0..3000)
        .map(|j| {
            let s = j as f64 * 1e-3;
            let p = [
                (0.4 + 0.1 * (2.0 * s).sin()) as f32,
                (-0.2 + 0.15 * s * s) as f32,
                (0.3 + 0.05 * (5.0 * s).cos()) as f32,
            ];
            let q = UnitQuaternion::from_scaled_axis(Vector3::new(0.2, 0.1, 1.0) * (0.6 * s));
            let gripper = if j < switch_at { 0.08 } else { 0.0 };
            sample(s as f32, p, q32(&q), gripper)
        })
        .collect();
    let mut demo = recorded.clone();
    let report = condition(&mut demo, &config).unwrap();
    let stored = &demo[..report.samples_out as usize];
    assert_eq!(report.merged, 0);
    // 5 ms apart from 1 ms: about four of five samples go.
    assert!(report.thinned() > 2000, "{report:?}");
    assert_eq!(stored.first(), recorded.first());
    assert_eq!(stored.last(), recorded.last());
    // Smoothing moves the switch's pose (within the tolerances), not its time.
    let switch = &recorded[switch_at];
    let is_switch = |s: &DemoSample| s.t == switch.t && s.gripper == switch.gripper;
    assert!(stored.iter().any(is_switch), "switch not kept");
    for w in stored.windows(2) {
        let end = is_switch(&w[1]) || w[1] == recorded[recorded.len() - 1];
        assert!(
            w[1].t - w[0].t >= config.min_step || end,
            "{} -> {}",
            w[0].t,
            w[1].t
        );
    }
    // Every recorded sample against the stored path at its time.
    let tol_p = 2.0 * f64::from(config.position_tolerance) + POSITION_SLACK;
    let tol_a = 2.0 * f64::from(config.orientation_tolerance) + ANGLE_SLACK;
    for r in &recorded {
        let k = stored
            .partition_point(|s| s.t <= r.t)
            .clamp(1, stored.len() - 1);
        let (a, b) = (&stored[k - 1], &stored[k]);
        let share = f64::from((r.t - a.t) / (b.t - a.t)).clamp(0.0, 1.0);
        let chord = v64(a.pose.position).lerp(&v64(b.pose.position), share);
        let turn = uq(a.pose.orientation).slerp(&uq(b.pose.orientation), share);
        let d = (v64(r.pose.position) - chord).norm();
        let angle = uq(r.pose.orientation).angle_to(&turn);
        assert!(
            d <= tol_p && angle <= tol_a,
            "t {}: {d} m, {angle} rad",
            r.t
        );
    }

    let mut demo = recorded.clone();
    let unthinned = ConditionConfig {
        min_step: 0.0,
        ..config
    };
    let report = condition(&mut demo, &unthinned).unwrap();
    assert_eq!(report.thinned(), 0);
    assert_eq!(report.samples_out as usize, recorded.len());
}
