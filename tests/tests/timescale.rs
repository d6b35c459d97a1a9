//! Time scaling within limits (`teachonce_core::TimeScaler`): every finite
//! difference of the stream at the control rate within every limit, path time
//! monotone to the path's end, the path itself kept, and the unscaled stream bit for
//! bit where it already fits; on random paths with sharp corners and stops, and on
//! the RAIL REACHING pair of the issue.

use std::path::{Path, PathBuf};

use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use teachonce::pipeline::{adapt_to, learn_files, read_new_scene, LearnOptions};
use teachonce_core::{
    adapt, learn, AdaptConfig, Adaptation, Cursor, DemoSample, LearnConfig, Pose, Program,
    ScaleStatus, ScaledTick, Setpoint, TimeLimits, TimeScaleError, TimeScaler,
};
use teachonce_tests::{boxed, pose_bits, q32, setpoint_bits, uq, v64};

type PathProg = Program<256, 2, 4>;
/// The look-ahead window of the tests, samples.
const WINDOW: usize = teachonce_core::LOOKAHEAD;

/// Runs a scaler to the end; panics past `max_ticks` (a stall).
fn run<const N: usize, const M: usize, const S: usize>(
    limits: &TimeLimits,
    rate: f32,
    program: &Program<N, M, S>,
    adaptation: &Adaptation<M, S>,
    max_ticks: usize,
) -> Result<Vec<ScaledTick>, TimeScaleError> {
    let mut scaler = TimeScaler::<WINDOW>::new(limits, rate)?;
    let mut out = Vec::new();
    loop {
        let tick = scaler.next(program, adaptation)?;
        out.push(tick);
        if tick.status == ScaleStatus::Finished {
            return Ok(out);
        }
        assert!(out.len() < max_ticks, "no end after {max_ticks} ticks");
    }
}

/// The unscaled stream at `rate` (what `adapt --rate` writes today).
fn unscaled<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
    adaptation: &Adaptation<M, S>,
    rate: f32,
) -> Vec<Setpoint> {
    let blank = Setpoint {
        t: 0.0,
        pose: Pose::IDENTITY,
        gripper: 0.0,
        segment: 0,
    };
    let mut out = vec![blank; adaptation.resample_len(program, rate).expect("rate")];
    let n = adaptation
        .resample_into(program, rate, &mut out)
        .expect("resample");
    out.truncate(n);
    out
}

/// Peaks of the finite differences at period `1 / rate` of consecutive setpoints,
/// at rest before the first and after the last (in `f64`, of the `f32` setpoints).
#[derive(Clone, Copy, Debug, Default)]
struct Peaks {
    speed: f64,
    acceleration: f64,
    angular_speed: f64,
    angular_acceleration: f64,
    jerk: f64,
    angular_jerk: f64,
}

fn measure(points: &[Setpoint], rate: f64) -> Peaks {
    let h = 1.0 / rate;
    let mut linear = vec![Vector3::zeros()];
    let mut angular = vec![Vector3::zeros()];
    for w in points.windows(2) {
        linear.push((v64(w[1].pose.position) - v64(w[0].pose.position)) / h);
        let turn = uq(w[1].pose.orientation) * uq(w[0].pose.orientation).inverse();
        angular.push(turn.scaled_axis() / h);
    }
    linear.push(Vector3::zeros());
    angular.push(Vector3::zeros());
    let mut p = Peaks::default();
    for k in 1..linear.len() {
        p.speed = p.speed.max(linear[k].norm());
        p.angular_speed = p.angular_speed.max(angular[k].norm());
        p.acceleration = p.acceleration.max((linear[k] - linear[k - 1]).norm() / h);
        p.angular_acceleration = p
            .angular_acceleration
            .max((angular[k] - angular[k - 1]).norm() / h);
    }
    // Jerk: the differences of consecutive accelerations (at rest on both sides).
    let second = |v: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
        let mut a = vec![Vector3::zeros()];
        a.extend(v.windows(2).map(|w| (w[1] - w[0]) / h));
        a.push(Vector3::zeros());
        a
    };
    let (a, alpha) = (second(&linear), second(&angular));
    for k in 1..a.len() {
        p.jerk = p.jerk.max((a[k] - a[k - 1]).norm() / h);
        p.angular_jerk = p.angular_jerk.max((alpha[k] - alpha[k - 1]).norm() / h);
    }
    p
}

/// How far `f32` rounding may take a measured peak past its limit: a few ulp of the
/// coordinates (and quaternion components) per setpoint, over `h` or `h^2`; the
/// unscaled grid's `f32` times (an ulp of the largest time, times the path speed);
/// for angular accelerations the composition of two rotations in a tick that
/// crosses a knot (`|w|^2 / 4`, second order); and 0.1 % of the limit.
fn allowance(points: &[Setpoint], path_speed: (f64, f64), limits: &TimeLimits, rate: f64) -> Peaks {
    let h = 1.0 / rate;
    let ulp = f64::from(f32::EPSILON);
    let p_max = points
        .iter()
        .flat_map(|s| s.pose.position)
        .fold(1e-3f64, |m, c| m.max(f64::from(c).abs()));
    let t_max = points
        .iter()
        .fold(1e-3f64, |m, s| m.max(f64::from(s.t).abs()));
    let position = 4.0 * ulp * p_max;
    let turn = 4.0 * ulp;
    let time = 2.0 * ulp * t_max;
    let w = f64::from(limits.max_angular_speed).min(path_speed.1);
    let slack = |l: f32| 1e-3 * f64::from(l).min(1e9);
    Peaks {
        speed: slack(limits.max_speed) + (position + time * path_speed.0) / h,
        acceleration: slack(limits.max_acceleration)
            + 2.0 * (position + time * path_speed.0) / (h * h),
        angular_speed: slack(limits.max_angular_speed) + (turn + time * path_speed.1) / h,
        angular_acceleration: slack(limits.max_angular_acceleration)
            + 2.0 * (turn + time * path_speed.1) / (h * h)
            + w * w / 4.0,
        jerk: slack(limits.max_jerk) + 4.0 * (position + time * path_speed.0) / (h * h * h),
        angular_jerk: slack(limits.max_angular_jerk)
            + 4.0 * (turn + time * path_speed.1) / (h * h * h)
            + w * w / (2.0 * h),
    }
}

/// Largest path speed (linear, angular) between the samples of `points`.
fn path_speed(points: &[Setpoint]) -> (f64, f64) {
    points.windows(2).fold((0.0, 0.0), |(v, w), s| {
        let dt = f64::from(s[1].t) - f64::from(s[0].t);
        let turn = uq(s[1].pose.orientation) * uq(s[0].pose.orientation).inverse();
        (
            v.max((v64(s[1].pose.position) - v64(s[0].pose.position)).norm() / dt),
            w.max(turn.angle() / dt),
        )
    })
}

/// Checks every property of a scaled stream against the unscaled path.
fn check_stream<const N: usize, const M: usize, const S: usize>(
    ticks: &[ScaledTick],
    limits: &TimeLimits,
    rate: f32,
    program: &Program<N, M, S>,
    adaptation: &Adaptation<M, S>,
) -> Result<(), TestCaseError> {
    let end = program.samples().len() - 1;
    check_stream_to(ticks, limits, rate, program, adaptation, end)
}

/// [`check_stream`] for a stream that ends at rest on sample `end`.
fn check_stream_to<const N: usize, const M: usize, const S: usize>(
    ticks: &[ScaledTick],
    limits: &TimeLimits,
    rate: f32,
    program: &Program<N, M, S>,
    adaptation: &Adaptation<M, S>,
    end: usize,
) -> Result<(), TestCaseError> {
    let n = program.samples().len();
    let knots: Vec<Setpoint> = (0..n)
        .map(|j| adaptation.sample(program, j).expect("sample"))
        .collect();
    let points: Vec<Setpoint> = ticks.iter().map(|t| t.setpoint).collect();
    let peaks = measure(&points, f64::from(rate));
    let slack = allowance(&points, path_speed(&knots), limits, f64::from(rate));
    let within = |what: &str, value: f64, limit: f32, slack: f64| {
        prop_assert!(
            value <= f64::from(limit) + slack,
            "{what} {value} above {limit} (+{slack})"
        );
        Ok(())
    };
    within("speed", peaks.speed, limits.max_speed, slack.speed)?;
    within(
        "acceleration",
        peaks.acceleration,
        limits.max_acceleration,
        slack.acceleration,
    )?;
    within(
        "angular speed",
        peaks.angular_speed,
        limits.max_angular_speed,
        slack.angular_speed,
    )?;
    within(
        "angular acceleration",
        peaks.angular_acceleration,
        limits.max_angular_acceleration,
        slack.angular_acceleration,
    )?;
    within("jerk", peaks.jerk, limits.max_jerk, slack.jerk)?;
    within(
        "angular jerk",
        peaks.angular_jerk,
        limits.max_angular_jerk,
        slack.angular_jerk,
    )?;
    // Path time: monotone, from the first sample to the last, never ahead of the
    // wall clock; ticks at the control period.
    let last = ticks.last().expect("a tick");
    prop_assert_eq!(last.status, ScaleStatus::Finished);
    prop_assert_eq!(ticks[0].path_time.to_bits(), knots[0].t.to_bits());
    prop_assert_eq!(last.path_time.to_bits(), knots[end].t.to_bits());
    prop_assert_eq!(
        setpoint_bits(&Setpoint {
            t: 0.0,
            ..last.setpoint
        }),
        setpoint_bits(&Setpoint {
            t: 0.0,
            ..knots[end]
        })
    );
    for (k, w) in ticks.windows(2).enumerate() {
        prop_assert!(w[1].path_time >= w[0].path_time, "tau falls at tick {k}");
        prop_assert!(w[0].status != ScaleStatus::Finished, "output after the end");
    }
    for (k, t) in ticks.iter().enumerate() {
        let wall = f64::from(knots[0].t) + k as f64 / f64::from(rate);
        let tol = 1e-5 * wall.abs().max(1.0) + 1e-6;
        // The unscaled stream's last setpoint is at the last sample's own time, at
        // most a tick before the grid's.
        let early = if k + 1 == ticks.len() {
            1.0 / f64::from(rate)
        } else {
            0.0
        };
        let t_k = f64::from(t.setpoint.t);
        prop_assert!(
            t_k <= wall + tol && t_k >= wall - early - tol,
            "tick {} at {}",
            k,
            t_k
        );
        prop_assert!(f64::from(t.path_time) <= f64::from(t.setpoint.t) + 1e-5);
    }
    // The path is kept: every setpoint is the unscaled path's point at its path
    // time (gripper included), up to the rounding of that time; with a jerk filter
    // within its stated deviation of the path (the polyline of the samples).
    let scaler = TimeScaler::<WINDOW>::new(limits, rate).expect("limits");
    let h = 1.0 / rate;
    let planned = scaler.limits();
    let filter = scaler.filter();
    if !filter.is_identity() {
        let tolerance = f64::from(filter.deviation_bound(planned.max_acceleration, h));
        let turn_tolerance = f64::from(filter.deviation_bound(planned.max_angular_acceleration, h));
        let (_, w) = path_speed(&knots);
        for t in ticks {
            let j = knots.partition_point(|k| k.t <= t.path_time);
            let p = v64(t.setpoint.pose.position);
            let d = (j.saturating_sub(4)..(j + 4).min(n))
                .map(|i| {
                    let a = v64(knots[i].pose.position);
                    let b = v64(knots[(i + 1).min(n - 1)].pose.position);
                    let ab = b - a;
                    let s = if ab.norm_squared() > 0.0 {
                        ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
                    } else {
                        0.0
                    };
                    (a + ab * s - p).norm()
                })
                .fold(f64::INFINITY, f64::min);
            prop_assert!(
                d <= tolerance * 1.01 + 1e-6,
                "{d} m off the path at tau {} (tolerance {tolerance})",
                t.path_time
            );
            let on_path = adaptation
                .setpoint_at(program, &mut Cursor::default(), t.path_time)
                .expect("setpoint");
            let turn =
                (uq(on_path.pose.orientation) * uq(t.setpoint.pose.orientation).inverse()).angle();
            // The mean path time lags the window's centre by at most a tick's turn.
            prop_assert!(
                turn <= turn_tolerance * 1.01
                    + w.min(f64::from(planned.max_angular_speed)) * f64::from(h)
                    + 1e-5,
                "{turn} rad off the path at tau {}",
                t.path_time
            );
        }
        return Ok(());
    }
    // The path is kept: every setpoint is the unscaled path's point at its path
    // time (gripper included), up to the rounding of that time.
    let mut cursor = Cursor::default();
    let (v, w) = path_speed(&knots);
    for t in ticks {
        let on_path = adaptation
            .setpoint_at(program, &mut cursor, t.path_time)
            .expect("setpoint");
        let dt = f64::from(f32::EPSILON) * f64::from(t.path_time).abs().max(1.0) * 2.0;
        let d = (v64(on_path.pose.position) - v64(t.setpoint.pose.position)).norm();
        prop_assert!(
            d <= v * dt + 1e-6,
            "{d} m off the path at tau {}",
            t.path_time
        );
        let turn =
            (uq(on_path.pose.orientation) * uq(t.setpoint.pose.orientation).inverse()).angle();
        prop_assert!(
            turn <= w * dt + 1e-5,
            "{turn} rad off the path at tau {}",
            t.path_time
        );
        // A path time rounded onto a knot may name the next segment.
        let before = adaptation
            .setpoint_at(program, &mut Cursor::default(), t.path_time - dt as f32)
            .expect("setpoint");
        prop_assert!(
            t.setpoint.segment == on_path.segment || t.setpoint.segment == before.segment,
            "segment {} at tau {}",
            t.setpoint.segment,
            t.path_time
        );
        prop_assert!((on_path.gripper - t.setpoint.gripper).abs() <= 1e-5);
    }
    // Bit for bit the unscaled stream up to the first slow-down.
    let reference = unscaled(program, adaptation, rate);
    for (k, t) in ticks
        .iter()
        .take_while(|t| t.status == ScaleStatus::Unscaled)
        .enumerate()
    {
        prop_assert_eq!(
            setpoint_bits(&t.setpoint),
            setpoint_bits(&reference[k]),
            "tick {}",
            k
        );
    }
    Ok(())
}

/// A random path: straight legs between random points (sharp corners), turning
/// the tool on some, with stops (repeated samples) between some; samples 3.5 to 12
/// control periods apart.
fn arb_path(rate: f32) -> impl Strategy<Value = Vec<DemoSample>> {
    let leg = (
        prop::array::uniform3(-0.4f64..0.4),
        1usize..15,
        0usize..4,
        prop::option::of((prop::array::uniform3(-1.0f64..1.0), 0.0f64..1.5)),
        0.0f64..0.08,
    );
    (
        prop::array::uniform3(-0.4f64..0.4),
        prop::collection::vec(leg, 1..6),
        prop::collection::vec(3.5f64..12.0, 128),
    )
        .prop_map(move |(start, legs, gaps)| {
            let h = 1.0 / f64::from(rate);
            let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
            let mut here = Vector3::from(start);
            let mut q = down;
            let mut gripper = 0.04;
            let mut out: Vec<(Vector3<f64>, UnitQuaternion<f64>, f64)> = vec![(here, q, gripper)];
            for (to, steps, stop, turn, g) in legs {
                let to = Vector3::from(to);
                let q_to = match turn {
                    Some((axis, angle)) if axis.iter().any(|a| a.abs() > 1e-3) => {
                        UnitQuaternion::from_axis_angle(
                            &nalgebra::Unit::new_normalize(Vector3::from(axis)),
                            angle,
                        ) * q
                    }
                    _ => q,
                };
                for i in 1..=steps {
                    let s = i as f64 / steps as f64;
                    out.push((here + (to - here) * s, q.slerp(&q_to, s), gripper));
                }
                here = to;
                q = q_to;
                gripper = g;
                for _ in 0..stop {
                    out.push((here, q, gripper));
                }
            }
            let mut t = 0.0;
            out.iter()
                .zip(gaps.iter().cycle())
                .enumerate()
                .map(|(j, ((p, q, g), gap))| {
                    if j > 0 {
                        t += gap * h;
                    }
                    DemoSample {
                        t: t as f32,
                        pose: Pose {
                            position: [p.x as f32, p.y as f32, p.z as f32],
                            orientation: q32(q),
                        },
                        gripper: *g as f32,
                    }
                })
                .collect()
        })
}

fn learned(demo: &[DemoSample]) -> Box<PathProg> {
    let mut program = boxed::<256, 2, 4>();
    learn(demo, &[], &LearnConfig::default(), &mut program).expect("learn");
    program
}

fn scaled_limits(base: &TimeLimits, factors: [f32; 4]) -> TimeLimits {
    TimeLimits {
        max_speed: base.max_speed * factors[0],
        max_acceleration: base.max_acceleration * factors[1],
        max_angular_speed: base.max_angular_speed * factors[2],
        max_angular_acceleration: base.max_angular_acceleration * factors[3],
        ..*base
    }
}

/// `limits` with jerk limits that need a filter about `width` setpoints wide at
/// `rate` (`None`: no jerk limit; above 16, the accelerations are planned lower).
fn with_jerk(limits: TimeLimits, rate: f32, width: Option<f32>) -> TimeLimits {
    let Some(width) = width else {
        return limits;
    };
    let jerk = |a: f32| 2.0 * a.min(1e6) * rate / width;
    TimeLimits {
        max_jerk: jerk(limits.max_acceleration),
        max_angular_jerk: jerk(limits.max_angular_acceleration),
        ..limits
    }
}

/// The path's own peaks scaled by `factors`, the angular ones finite (a path that
/// never turns has none).
fn path_limits(program: &PathProg, rate: f32, factors: [f32; 4]) -> TimeLimits {
    let limits = scaled_limits(
        &TimeLimits::from_demonstration(program, rate).expect("limits"),
        factors,
    );
    TimeLimits {
        max_angular_speed: limits.max_angular_speed.min(1e9),
        max_angular_acceleration: limits.max_angular_acceleration.min(1e9),
        ..limits
    }
}

fn arb_case() -> impl Strategy<Value = (f32, Vec<DemoSample>)> {
    prop_oneof![Just(200.0f32), Just(250.0), Just(400.0), Just(500.0)]
        .prop_flat_map(|rate| (Just(rate), arb_path(rate)))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    /// Random limits, from a twentieth of the path's own peaks to above them.
    #[test]
    fn scaled_stream_within_every_limit((rate, demo) in arb_case(),
                                        factors in prop::array::uniform4(0.05f32..1.5),
                                        width in prop::option::of(1.0f32..24.0)) {
        let program = learned(&demo);
        let adapted = adapt(&program, &demo[0].pose, &[], &AdaptConfig::default()).expect("adapt");
        let own = TimeLimits::from_demonstration(&program, rate).expect("limits");
        // A path that never turns has no angular limit of its own: give it one.
        let finite = |l: f32| if l.is_finite() { l } else { 1.0 };
        let base = TimeLimits {
            max_speed: finite(own.max_speed),
            max_acceleration: finite(own.max_acceleration),
            max_angular_speed: finite(own.max_angular_speed),
            max_angular_acceleration: finite(own.max_angular_acceleration),
            ..TimeLimits::UNLIMITED
        };
        let limits = with_jerk(scaled_limits(&base, factors), rate, width);
        let ticks = run(&limits, rate, &program, adapted.adaptation(), 10_000_000).expect("scale");
        check_stream(&ticks, &limits, rate, &program, adapted.adaptation())?;
        let unscaled_len = unscaled(&program, adapted.adaptation(), rate).len();
        prop_assert!(ticks.len() + 1 >= unscaled_len, "faster than the demonstration");
    }

    /// Limits at or above the path's own peaks: the unscaled stream, bit for bit.
    #[test]
    fn fitting_path_is_not_retimed((rate, demo) in arb_case(),
                                   factors in prop::array::uniform4(1.0f32..4.0)) {
        let program = learned(&demo);
        let adapted = adapt(&program, &demo[0].pose, &[], &AdaptConfig::default()).expect("adapt");
        let limits = scaled_limits(&TimeLimits::from_demonstration(&program, rate).expect("limits"), factors);
        let ticks = run(&limits, rate, &program, adapted.adaptation(), 10_000_000).expect("scale");
        let reference = unscaled(&program, adapted.adaptation(), rate);
        prop_assert_eq!(ticks.len(), reference.len());
        for (k, (t, r)) in ticks.iter().zip(&reference).enumerate() {
            prop_assert!(t.status != ScaleStatus::Slowed, "slowed at tick {}", k);
            prop_assert_eq!(setpoint_bits(&t.setpoint), setpoint_bits(r), "tick {}", k);
            prop_assert_eq!(t.path_time.to_bits(), r.t.to_bits());
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Reloading the window from the same adaptation mid-motion changes nothing.
    #[test]
    fn reload_of_an_unchanged_path_is_seamless((rate, demo) in arb_case(),
                                               factors in prop::array::uniform4(0.05f32..1.5),
                                               at in 0.0f64..1.0) {
        let program = learned(&demo);
        let adapted = adapt(&program, &demo[0].pose, &[], &AdaptConfig::default()).expect("adapt");
        let limits = path_limits(&program, rate, factors);
        let whole = run(&limits, rate, &program, adapted.adaptation(), 10_000_000).expect("scale");
        let reload_at = ((whole.len() as f64 * at) as usize).max(1);
        let mut scaler = TimeScaler::<WINDOW>::new(&limits, rate).expect("limits");
        for (k, expected) in whole.iter().enumerate() {
            if k == reload_at {
                scaler.reload(&program, adapted.adaptation()).expect("reload");
            }
            let tick = scaler.next(&program, adapted.adaptation()).expect("tick");
            prop_assert_eq!(setpoint_bits(&tick.setpoint), setpoint_bits(&expected.setpoint), "tick {}", k);
        }
    }

    /// A pause at a random tick, resumed at once, while the stream slows, or once it
    /// is at rest (`None`: left paused until then): every property of a scaled
    /// stream holds across it (every limit, the path kept, path time monotone, its
    /// end); up to the pause it is the unpaused stream bit for bit; left paused it
    /// comes to rest at a sample of the path.
    #[test]
    fn a_pause_keeps_the_path_and_the_limits((rate, demo) in arb_case(),
                                             factors in prop::array::uniform4(0.05f32..1.5),
                                             width in prop::option::of(1.0f32..24.0),
                                             at in 0.0f64..1.0,
                                             resume_after in prop::option::of(0usize..40)) {
        let program = learned(&demo);
        let adapted = adapt(&program, &demo[0].pose, &[], &AdaptConfig::default()).expect("adapt");
        let a = adapted.adaptation();
        let limits = with_jerk(path_limits(&program, rate, factors), rate, width);
        let whole = run(&limits, rate, &program, a, 10_000_000).expect("scale");
        let pause_at = ((whole.len() as f64 * at) as usize).clamp(1, whole.len() - 1);
        let mut scaler = TimeScaler::<WINDOW>::new(&limits, rate).expect("limits");
        let mut ticks: Vec<ScaledTick> = Vec::new();
        let mut paused_for: Option<usize> = None;
        let mut rest = None;
        loop {
            if ticks.len() == pause_at {
                scaler.pause(&program, a).expect("pause");
                paused_for = Some(0);
            }
            if paused_for.is_some() && paused_for == resume_after {
                scaler.resume(&program, a).expect("resume while slowing");
                paused_for = None;
            }
            let tick = scaler.next(&program, a).expect("tick");
            prop_assert!(ticks.len() < 10_000_000, "no end");
            if let Some(k) = paused_for.as_mut() {
                *k += 1;
                if tick.status == ScaleStatus::Finished {
                    // At rest on the path: resumed from there.
                    prop_assert!(scaler.at_rest());
                    rest = Some(tick.path_time);
                    ticks.push(ScaledTick { status: ScaleStatus::Slowed, ..tick });
                    scaler.resume(&program, a).expect("resume from rest");
                    paused_for = None;
                    continue;
                }
            }
            ticks.push(tick);
            if tick.status == ScaleStatus::Finished {
                break;
            }
        }
        check_stream(&ticks, &limits, rate, &program, a)?;
        for (k, (t, w)) in ticks.iter().zip(&whole).take(pause_at).enumerate() {
            prop_assert_eq!(setpoint_bits(&t.setpoint), setpoint_bits(&w.setpoint), "tick {}", k);
        }
        if resume_after.is_none() {
            let rest = rest.expect("came to rest");
            let at_sample = (0..program.samples().len())
                .any(|j| a.sample(&program, j).expect("sample").t.to_bits() == rest.to_bits());
            prop_assert!(at_sample, "at rest at tau {} between samples", rest);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    /// A part of the path streamed on its own (`over`, a behavior's segment),
    /// extended to the path's end once its end comes into view (the behavior going
    /// straight on into its next segment), and in some cases stopped at a random tick
    /// (an object lost): every limit at every tick, the path kept, path time
    /// monotone, at rest on a sample of the path at the end. Extended, it is the
    /// stream of the whole range bit for bit, when the part's end was not in view
    /// from the start.
    #[test]
    fn a_segment_extended_or_stopped_keeps_the_path_and_the_limits(
        (rate, demo) in arb_case(),
        factors in prop::array::uniform4(0.05f32..1.5),
        width in prop::option::of(1.0f32..24.0),
        split in 0.1f64..0.9,
        stop in prop::option::of(0.0f64..1.0),
    ) {
        let program = learned(&demo);
        let adapted = adapt(&program, &demo[0].pose, &[], &AdaptConfig::default()).expect("adapt");
        let a = adapted.adaptation();
        let limits = with_jerk(path_limits(&program, rate, factors), rate, width);
        let n = program.samples().len();
        let part = ((n as f64 * split) as usize).clamp(1, n - 1);
        let stream = |part: usize, stop_at: Option<usize>| -> Result<(Vec<ScaledTick>, bool), TestCaseError> {
            let mut scaler = TimeScaler::<WINDOW>::new(&limits, rate).expect("limits");
            scaler.over(0, part);
            let in_view_at_start = scaler.end_in_view();
            let (mut ticks, mut extended, mut stopped) = (Vec::new(), false, false);
            loop {
                if !extended && !stopped && scaler.end_in_view() {
                    match scaler.extend(n - 1, &program, a) {
                        Ok(e) => extended = e,
                        // As the conductor: not now (a start's first tick can be
                        // refused), asked again at the next tick.
                        Err(TimeScaleError::CannotSlowInTime { .. }) => {}
                        Err(e) => return Err(TestCaseError::fail(format!("extend: {e:?}"))),
                    }
                }
                if Some(ticks.len()) == stop_at {
                    scaler.stop_soon();
                    stopped = true;
                }
                let tick = scaler.next(&program, a).expect("tick");
                ticks.push(tick);
                prop_assert!(ticks.len() < 10_000_000, "no end");
                if tick.status == ScaleStatus::Finished {
                    return Ok((ticks, in_view_at_start));
                }
            }
        };
        let (whole, _) = stream(n - 1, None)?;
        let stop_at = stop.map(|s| ((whole.len() as f64 * s) as usize).max(1));
        let (ticks, in_view_at_start) = stream(part, stop_at)?;
        let last = ticks.last().expect("a tick");
        let end = (0..n).find(|&j| a.sample(&program, j).expect("sample").t.to_bits() == last.path_time.to_bits());
        prop_assert!(end.is_some(), "at rest at tau {} between samples", last.path_time);
        check_stream_to(&ticks, &limits, rate, &program, a, end.unwrap_or(0))?;
        if stop_at.is_none_or(|k| k >= ticks.len()) {
            prop_assert_eq!(end, Some(n - 1));
            if !in_view_at_start {
                prop_assert_eq!(ticks.len(), whole.len());
                for (k, (t, w)) in ticks.iter().zip(&whole).enumerate() {
                    prop_assert_eq!(setpoint_bits(&t.setpoint), setpoint_bits(&w.setpoint), "tick {}", k);
                }
            }
        }
    }
}

#[test]
fn limits_are_checked_with_their_culprit() {
    use teachonce_core::Limit;
    let bad = TimeLimits {
        max_angular_speed: -1.0,
        ..TimeLimits::UNLIMITED
    };
    assert_eq!(
        TimeScaler::<4>::new(&bad, 1000.0).err(),
        Some(TimeScaleError::BadLimit {
            limit: Limit::AngularSpeed,
            value: -1.0
        })
    );
    let nan = TimeLimits {
        max_acceleration: f32::NAN,
        ..TimeLimits::UNLIMITED
    };
    assert!(matches!(
        nan.check(),
        Err(TimeScaleError::BadLimit {
            limit: Limit::Acceleration,
            ..
        })
    ));
    assert_eq!(
        TimeScaler::<4>::new(&TimeLimits::UNLIMITED, 0.0).err(),
        Some(TimeScaleError::BadRate)
    );
}

/// The RAIL data set root (see tests/tests/rail.rs), or `None` with a message.
/// A path that leaves the jerk filter's fixed-point range (16 m from the origin) is
/// refused when its first sample beyond it enters the window, naming that sample; the
/// same path 10 m from the origin streams within the limits.
#[test]
fn a_path_beyond_the_filters_range_is_refused_with_its_sample() {
    let demo_at = |x0: f32| -> Vec<DemoSample> {
        (0..100)
            .map(|j| DemoSample {
                t: j as f32 * 0.01,
                pose: Pose {
                    position: [x0 + j as f32 * 0.002, 0.0, 0.5],
                    orientation: [1.0, 0.0, 0.0, 0.0],
                },
                gripper: 0.04,
            })
            .collect()
    };
    let jerky = TimeLimits {
        max_speed: 1.7,
        max_acceleration: 13.0,
        max_jerk: 6500.0,
        ..TimeLimits::UNLIMITED
    };
    let start = |demo: &[DemoSample]| demo[0].pose;
    // From 15.95 m to 16.148 m: it crosses 16 m.
    for (x0, beyond) in [(10.0f32, false), (15.95, true)] {
        let demo = demo_at(x0);
        let program = learned(&demo);
        let adapted = adapt(&program, &start(&demo), &[], &AdaptConfig::default()).expect("adapt");
        let first_beyond = program
            .samples()
            .iter()
            .position(|s| s.sample.pose.position[0] >= 16.0);
        let result = run(&jerky, 1000.0, &program, adapted.adaptation(), 100_000);
        if beyond {
            assert_eq!(
                result.err(),
                Some(TimeScaleError::OutOfRange {
                    sample: first_beyond.expect("a sample beyond 16 m")
                })
            );
        } else {
            assert_eq!(first_beyond, None);
            let ticks = result.expect("within the range");
            assert_eq!(ticks.last().map(|t| t.status), Some(ScaleStatus::Finished));
        }
    }
}

fn rail_dir() -> Option<PathBuf> {
    let dir = match std::env::var_os("TEACHONCE_RAIL_DIR") {
        Some(d) => PathBuf::from(d),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/rail"),
    };
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("SKIPPED: RAIL data set {} not found", dir.display());
        None
    }
}

/// REACHING u01_d01 learned, and its own peaks at `rate`.
fn reaching_u01_d01(dir: &Path, rate: f32) -> (teachonce::pipeline::Learned, TimeLimits) {
    let learned = learn_files(
        &dir.join("u01_d01.csv"),
        &dir.join("u01_d01.scene.json"),
        &LearnOptions::default(),
    )
    .expect("learn");
    let limits = TimeLimits::from_demonstration(&learned.program, rate).expect("limits");
    (learned, limits)
}

/// The pair: REACHING u01_d01 adapted to u01_d02's scene runs at 2.04
/// times the demonstrated peak speed unscaled. With the demonstration's own peaks
/// (at the device's 1 kHz) as limits, it stays within them, takes longer, and
/// keeps the path; in its own scene, from its first sample, it is not retimed.
#[test]
fn rail_reaching_pair_within_the_demonstrations_peaks() {
    let Some(dir) = rail_dir().map(|root| root.join("REACHING")) else {
        return;
    };
    let rate = 1000.0f32;
    let (learned, limits) = reaching_u01_d01(&dir, rate);
    let program = &learned.program;

    let scene = read_new_scene(
        &dir.join("u01_d02.scene.json"),
        program,
        &learned.resources,
        false,
    )
    .expect("scene");
    let adapted = adapt_to(program, &scene, &AdaptConfig::default()).expect("adapt");
    let started = std::time::Instant::now();
    let ticks = run(&limits, rate, program, adapted.adaptation(), 100_000_000).expect("scale");
    let elapsed = started.elapsed();
    check_stream(&ticks, &limits, rate, program, adapted.adaptation()).expect("properties");
    let reference = unscaled(program, adapted.adaptation(), rate);
    let before = measure(&reference, f64::from(rate));
    let after = measure(
        &ticks.iter().map(|t| t.setpoint).collect::<Vec<_>>(),
        f64::from(rate),
    );
    let duration = |n: usize| (n - 1) as f64 / f64::from(rate);
    let ratio = duration(ticks.len()) / duration(reference.len());
    println!(
        "RAIL REACHING u01_d01 -> u01_d02 at {rate} Hz: limits {limits:?}\n  unscaled {:.3} s, peaks {before:?}\n  scaled {:.3} s (x{ratio:.3}), peaks {after:?}\n  {} ticks in {elapsed:?}",
        duration(reference.len()),
        duration(ticks.len()),
        ticks.len(),
    );
    assert!(
        before.speed > f64::from(limits.max_speed),
        "the pair is too fast unscaled"
    );
    assert!(ratio > 1.0, "not slower");

    // Its own scene from its first sample: nothing to retime.
    let mut own = read_new_scene(
        &dir.join("u01_d01.scene.json"),
        program,
        &learned.resources,
        false,
    )
    .expect("scene");
    own.start = program.samples()[0].sample.pose;
    let adapted = adapt_to(program, &own, &AdaptConfig::default()).expect("adapt");
    let ticks = run(&limits, rate, program, adapted.adaptation(), 100_000_000).expect("scale");
    let reference = unscaled(program, adapted.adaptation(), rate);
    assert_eq!(ticks.len(), reference.len());
    for (k, (t, r)) in ticks.iter().zip(&reference).enumerate() {
        assert_ne!(t.status, ScaleStatus::Slowed, "slowed at tick {k}");
        assert_eq!(setpoint_bits(&t.setpoint), setpoint_bits(r), "tick {k}");
    }
}

/// Samples closer than about three control periods leave no free stretch between
/// the knots' zones, where the scaler could brake: refused, naming the sample.
#[test]
fn samples_denser_than_the_control_rate_allows_are_refused() {
    let demo: Vec<DemoSample> = (0..40)
        .map(|j| DemoSample {
            t: j as f32 * 0.01,
            pose: Pose {
                position: [0.01 * j as f32, 0.0, 0.3],
                orientation: [1.0, 0.0, 0.0, 0.0],
            },
            gripper: 0.0,
        })
        .collect();
    let program = learned(&demo);
    let adapted = adapt(&program, &demo[0].pose, &[], &AdaptConfig::default()).expect("adapt");
    let slow = TimeLimits {
        max_speed: 0.5,
        ..TimeLimits::UNLIMITED
    };
    // 100 Hz samples at a 100 Hz control rate.
    assert!(matches!(
        run(&slow, 100.0, &program, adapted.adaptation(), 100_000),
        Err(TimeScaleError::WindowTooShort {
            capacity: WINDOW,
            ..
        })
    ));
    // At 400 Hz there is room: half the speed, about twice the time.
    let ticks = run(&slow, 400.0, &program, adapted.adaptation(), 100_000).expect("scale");
    check_stream(&ticks, &slow, 400.0, &program, adapted.adaptation()).expect("properties");
    let duration = TimeScaler::<WINDOW>::duration(&slow, 400.0, &program, adapted.adaptation())
        .expect("duration");
    assert_eq!(duration, ticks.last().expect("tick").setpoint.t - demo[0].t);
    assert!(duration > 2.0 * demo[39].t, "{duration}");
}

/// Every RAIL demonstration of both tasks adapted to the next one's scene at 1 kHz,
/// with its own peaks as limits, and with those capped by the device's default
/// limits (`Limits::default()`: 1.5 m/s, 50 m/s^2): within them, to the end, on
/// the path.
#[test]
fn every_rail_pair_within_the_demonstrations_peaks() {
    let Some(root) = rail_dir() else { return };
    let rate = 1000.0f32;
    let device = teachonce_core::wire::Limits::default();
    for task in ["REACHING", "PUSHING"] {
        let mut csvs: Vec<PathBuf> = std::fs::read_dir(root.join(task))
            .expect("task dir")
            .map(|e| e.expect("entry").path())
            .filter(|p| p.extension().is_some_and(|x| x == "csv"))
            .collect();
        csvs.sort();
        for capped in [false, true] {
            let (mut ratios, mut slowed) = (Vec::new(), 0);
            for (i, csv) in csvs.iter().enumerate() {
                let next = csvs[(i + 1) % csvs.len()].with_extension("scene.json");
                let learned = learn_files(
                    csv,
                    &csv.with_extension("scene.json"),
                    &LearnOptions::default(),
                )
                .expect("learn");
                let program = &learned.program;
                let limits = if capped {
                    teachonce_core::device::device_time_limits(program, &device, rate)
                } else {
                    TimeLimits::from_demonstration(program, rate)
                }
                .expect("limits");
                let scene =
                    read_new_scene(&next, program, &learned.resources, false).expect("scene");
                let adapted = adapt_to(program, &scene, &AdaptConfig::default()).expect("adapt");
                let what = format!("{} -> {}", csv.display(), next.display());
                let ticks = run(&limits, rate, program, adapted.adaptation(), 100_000_000)
                    .unwrap_or_else(|e| panic!("{what}: {e:?}"));
                check_stream(&ticks, &limits, rate, program, adapted.adaptation())
                    .unwrap_or_else(|e| panic!("{what}: {e}"));
                let reference = unscaled(program, adapted.adaptation(), rate);
                ratios.push((ticks.len() - 1) as f64 / (reference.len() - 1) as f64);
                slowed += usize::from(ticks.iter().any(|t| t.status == ScaleStatus::Slowed));
            }
            ratios.sort_by(f64::total_cmp);
            println!(
                "{task}{}: {} pairs, {slowed} slowed; duration ratio median {:.3}, max {:.3}",
                if capped { " (device limits)" } else { "" },
                ratios.len(),
                ratios[ratios.len() / 2],
                ratios[ratios.len() - 1]
            );
        }
    }
}

/// A scene update while moving: the REACHING demonstration starts in its own
/// scene, the target moves to u01_d02's place a second in. The reloaded scaler
/// either goes on from where it is, within the limits, to the changed path's end,
/// or refuses (the path changed under the tool faster than it can slow down) and
/// goes on with the old adaptation exactly as if nothing happened.
#[test]
fn rail_scene_update_while_moving() {
    let Some(dir) = rail_dir().map(|root| root.join("REACHING")) else {
        return;
    };
    let rate = 1000.0f32;
    let (learned, limits) = reaching_u01_d01(&dir, rate);
    let program = &learned.program;
    let own = read_new_scene(
        &dir.join("u01_d01.scene.json"),
        program,
        &learned.resources,
        false,
    )
    .expect("scene");
    let old = adapt_to(program, &own, &AdaptConfig::default())
        .expect("adapt")
        .into_adaptation();
    let uninterrupted = run(&limits, rate, program, &old, 100_000_000).expect("scale");
    let moved = read_new_scene(
        &dir.join("u01_d02.scene.json"),
        program,
        &learned.resources,
        false,
    )
    .expect("scene");
    let n = program.samples().len();
    let mut outcomes = (0, 0);
    for update_at in [300, 1000, 3000] {
        let mut scaler = TimeScaler::<WINDOW>::new(&limits, rate).expect("limits");
        let mut ticks: Vec<ScaledTick> = (0..update_at)
            .map(|_| scaler.next(program, &old).expect("tick"))
            .collect();
        let segment = usize::from(ticks.last().expect("tick").setpoint.segment);
        let mut new = old.clone();
        new.update(program, &own.start, &moved.objects, segment + 1)
            .expect("update");
        let followed = match scaler.reload(program, &new) {
            Ok(()) => {
                outcomes.0 += 1;
                &new
            }
            Err(TimeScaleError::CannotSlowInTime { sample }) => {
                assert!(sample < n);
                outcomes.1 += 1;
                &old
            }
            Err(e) => panic!("reload: {e:?}"),
        };
        loop {
            let tick = scaler.next(program, followed).expect("tick");
            ticks.push(tick);
            if tick.status == ScaleStatus::Finished {
                break;
            }
        }
        let end = followed.sample(program, n - 1).expect("sample");
        let last = ticks.last().expect("tick").setpoint;
        assert_eq!(pose_bits(&last.pose), pose_bits(&end.pose));
        if std::ptr::eq(followed, &old) {
            assert_eq!(ticks.len(), uninterrupted.len());
            for (k, (a, b)) in ticks.iter().zip(&uninterrupted).enumerate() {
                assert_eq!(
                    setpoint_bits(&a.setpoint),
                    setpoint_bits(&b.setpoint),
                    "tick {k}"
                );
            }
        } else {
            // From the reload on, within the limits (the path itself may have moved
            // under the tool at the update: that is the update's, not the scaler's).
            let points: Vec<Setpoint> = ticks[update_at..].iter().map(|t| t.setpoint).collect();
            let peaks = measure(&points, f64::from(rate));
            let knots: Vec<Setpoint> = (0..n)
                .map(|j| new.sample(program, j).expect("sample"))
                .collect();
            let slack = allowance(&points, path_speed(&knots), &limits, f64::from(rate));
            assert!(
                peaks.speed <= f64::from(limits.max_speed) + slack.speed,
                "{peaks:?}"
            );
        }
    }
    println!(
        "scene updates followed {}, refused {}",
        outcomes.0, outcomes.1
    );
}

/// A 1 kHz robot log of REACHING u01_d01 (its distinct poses, linearly interpolated
/// at 1 ms: positions lerped, orientations slerped), written as a CSV.
fn reaching_u01_d01_at_1khz(dir: &Path, out: &Path) {
    let recorded = teachonce::format::demo_csv::read_demo(&dir.join("u01_d01.csv")).expect("csv");
    let samples = teachonce::convert::demo_samples(&recorded);
    let mut knots: Vec<DemoSample> = Vec::new();
    for (j, s) in samples.iter().enumerate() {
        if knots.last().is_none_or(|k| k.pose != s.pose) || j + 1 == samples.len() {
            knots.push(*s);
        }
    }
    let end = knots.last().expect("samples").t;
    let mut csv = String::from("t,x,y,z,qw,qx,qy,qz\n");
    let mut k = 0;
    for i in 0.. {
        let t = f64::from(knots[0].t) + f64::from(i) * 1e-3;
        // The last row is the recording's last sample, at least half a step later.
        let t = if f64::from(end) - t < 0.5e-3 {
            f64::from(end)
        } else {
            t
        };
        while k + 2 < knots.len() && f64::from(knots[k + 1].t) <= t {
            k += 1;
        }
        let (a, b) = (&knots[k], &knots[k + 1]);
        let s = ((t - f64::from(a.t)) / f64::from(b.t - a.t)).clamp(0.0, 1.0);
        let p = v64(a.pose.position).lerp(&v64(b.pose.position), s);
        let q = uq(a.pose.orientation).slerp(&uq(b.pose.orientation), s);
        csv.push_str(&format!(
            "{t:.6},{:.7},{:.7},{:.7},{:.7},{:.7},{:.7},{:.7}\n",
            p.x, p.y, p.z, q.w, q.i, q.j, q.k
        ));
        if t >= f64::from(end) {
            break;
        }
    }
    std::fs::write(out, csv).expect("write");
}

/// A recording at the control rate (1 kHz) is too dense for the time scaler, which
/// needs about 4 control periods between samples: conditioning thins it (default
/// 5 ms) within its tolerances, and the program learned from it adapts to
/// u01_d02's scene and streams at 1 kHz within its own peaks, close to the program
/// learned from the 100 Hz recording. Without thinning the scaler refuses it.
#[test]
fn a_1khz_recording_is_thinned_and_time_scales() {
    let Some(dir) = rail_dir().map(|root| root.join("REACHING")) else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let dense = tmp.path().join("u01_d01_1khz.csv");
    reaching_u01_d01_at_1khz(&dir, &dense);
    let scene = dir.join("u01_d01.scene.json");
    let rate = 1000.0f32;

    let learned = learn_files(&dense, &scene, &LearnOptions::default()).expect("learn");
    let c = learned.condition;
    let program = &learned.program;
    println!(
        "1 kHz REACHING u01_d01: {} samples recorded, {} merged, {} thinned, {} kept; deviation {:.3} mm, {:.4} rad",
        c.samples_in,
        c.merged,
        c.thinned(),
        c.samples_out,
        c.max_position_deviation * 1e3,
        c.max_orientation_deviation
    );
    assert!(learned.warnings.is_empty(), "{:?}", learned.warnings);
    assert!(c.thinned() > c.samples_in / 2, "{c:?}");
    assert!(c.max_position_deviation <= 1e-3 && c.max_orientation_deviation <= 0.01);
    let steps: Vec<f32> = program
        .samples()
        .windows(2)
        .map(|w| w[1].sample.t - w[0].sample.t)
        .collect();
    let min_step = steps.iter().copied().fold(f32::INFINITY, f32::min);
    println!("  closest stored samples {:.2} ms apart", min_step * 1e3);

    let limits = TimeLimits::from_demonstration(program, rate).expect("limits");
    let next = read_new_scene(
        &dir.join("u01_d02.scene.json"),
        program,
        &learned.resources,
        false,
    )
    .expect("scene");
    let adapted = adapt_to(program, &next, &AdaptConfig::default()).expect("adapt");
    let ticks = run(&limits, rate, program, adapted.adaptation(), 100_000_000).expect("scale");
    check_stream(&ticks, &limits, rate, program, adapted.adaptation()).expect("properties");

    // The same motion learned from the 100 Hz recording, unscaled, at 100 Hz.
    let (sparse, _) = reaching_u01_d01(&dir, rate);
    let adapted_sparse = adapt_to(&sparse.program, &next, &AdaptConfig::default()).expect("adapt");
    let a = unscaled(program, adapted.adaptation(), 100.0);
    let b = unscaled(&sparse.program, adapted_sparse.adaptation(), 100.0);
    let n = a.len().min(b.len());
    let gap = |k: usize| (v64(a[k].pose.position) - v64(b[k].pose.position)).norm();
    let mean = (0..n).map(gap).sum::<f64>() / n as f64;
    let worst = (0..n).map(gap).fold(0.0, f64::max);
    println!(
        "  against the 100 Hz recording's program in u01_d02's scene: mean {:.2} mm, max {:.2} mm",
        mean * 1e3,
        worst * 1e3
    );
    assert!(
        a.len().abs_diff(b.len()) <= 1,
        "{} against {}",
        a.len(),
        b.len()
    );
    assert!(mean < 1e-3 && worst < 3e-3, "mean {mean} m, max {worst} m");

    // Not thinned: too dense for the scaler at 1 kHz.
    let unthinned = LearnOptions {
        condition_min_step_ms: Some(0.0),
        ..LearnOptions::default()
    };
    let learned = learn_files(&dense, &scene, &unthinned).expect("learn");
    assert_eq!(learned.condition.thinned(), 0);
    let program = &learned.program;
    let limits = TimeLimits::from_demonstration(program, rate).expect("limits");
    let adapted = adapt_to(program, &next, &AdaptConfig::default()).expect("adapt");
    assert!(matches!(
        run(&limits, rate, program, adapted.adaptation(), 100_000_000),
        Err(TimeScaleError::WindowTooShort { .. })
    ));
}
