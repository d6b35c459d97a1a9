//! The joint-space check of a setpoint stream (`teachonce check`, `adapt --robot`):
//! inverse kinematics at every control tick, seeded with the previous tick's
//! solution (the first from `--start-joints` or the arm's rest posture), a redundant
//! arm's posture pulled toward its rest in the null space; then reach, joint limits,
//! joint velocity, acceleration and jerk as finite differences at the control period
//! (at rest before the first and after the last setpoint, as the stream), and the
//! closest approach to a singularity.

use nalgebra::{DVector, Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use teachonce_core::Setpoint;

use super::Arm;

/// A solution farther than this from its setpoint means out of reach (m, rad).
pub const REACH_TOLERANCE: (f64, f64) = (1e-6, 1e-5);
/// Null-space gain toward the rest posture, per metre of tool travel (a turn of
/// 1 rad counts as 0.1 m): a redundant arm's posture relaxes toward rest as the
/// tool moves, and never while it is at rest (so the joints rest with the tool and
/// the posture's motion is as smooth as the tool's).
pub const NULL_SPACE_GAIN: f64 = 2.0;

/// What failed first (time order) and by how much.
#[derive(Clone, Debug, PartialEq)]
pub enum Violation {
    /// No joint angles put the tool at the setpoint.
    Unreachable {
        /// Setpoint time, s.
        t: f64,
        /// How far the closest solution found stays from it, m.
        distance: f64,
        /// Its orientation error, rad.
        angle: f64,
    },
    /// A joint angle beyond its range.
    Position {
        /// Setpoint time, s.
        t: f64,
        /// Joint index (0-based).
        joint: usize,
        /// rad.
        value: f64,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// A finite difference over its limit: `order` 1 velocity, 2 acceleration, 3 jerk.
    Rate {
        /// Setpoint time, s.
        t: f64,
        /// Joint index (0-based).
        joint: usize,
        /// 1, 2 or 3.
        order: u8,
        /// rad/s^order.
        value: f64,
        /// The limit.
        limit: f64,
    },
}

impl Violation {
    /// The setpoint time.
    pub fn t(&self) -> f64 {
        match self {
            Violation::Unreachable { t, .. }
            | Violation::Position { t, .. }
            | Violation::Rate { t, .. } => *t,
        }
    }
}

/// Largest value against its limit, per joint.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Peak {
    /// The value, rad/s^order.
    pub value: f64,
    /// Its time, s.
    pub t: f64,
    /// value / limit.
    pub ratio: f64,
}

/// The check of one stream.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Report {
    /// Joint angles per setpoint.
    pub q: Vec<DVector<f64>>,
    /// Setpoint times, s.
    pub t: Vec<f64>,
    /// The violations: the first of each kind per joint, and the first setpoint
    /// out of reach.
    pub violations: Vec<Violation>,
    /// Per joint: the smallest distance to a joint limit, rad.
    pub margin: Vec<f64>,
    /// Per joint, velocity, acceleration and jerk peaks.
    pub peaks: Vec<[Peak; 3]>,
    /// Smallest singular value of the Jacobian met, and its time.
    pub sigma_min: (f64, f64),
    /// Largest IK error over the reachable setpoints: position (m), orientation (rad).
    pub ik_error: (f64, f64),
}

impl Report {
    /// Whether everything held.
    pub fn passed(&self) -> bool {
        self.violations.is_empty()
    }

    /// What to say first: a setpoint out of reach (no slowing helps; joint rates
    /// grow without bound as the arm stretches toward it), else the first
    /// violation in time.
    pub fn first(&self) -> Option<&Violation> {
        self.violations
            .iter()
            .find(|v| matches!(v, Violation::Unreachable { .. }))
            .or_else(|| {
                self.violations
                    .iter()
                    .min_by(|a, b| a.t().total_cmp(&b.t()))
            })
    }

    /// The time dilation that would bring every joint rate within its limit: the
    /// smallest `(limit / peak)^(1 / order)` (1 when all hold). Speeds scale with
    /// it, accelerations with its square, jerks with its cube.
    pub fn dilation(&self) -> f64 {
        self.peaks
            .iter()
            .flat_map(|p| p.iter().enumerate())
            .filter(|(_, p)| p.ratio > 1.0)
            .map(|(order, p)| p.ratio.powf(-1.0 / (order as f64 + 1.0)))
            .fold(1.0, f64::min)
    }
}

/// `tool2world` of a setpoint, in `f64`.
pub fn isometry(sp: &Setpoint) -> Isometry3<f64> {
    let [x, y, z] = sp.pose.position.map(f64::from);
    let [w, i, j, k] = sp.pose.orientation.map(f64::from);
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_quaternion(Quaternion::new(w, i, j, k)),
    )
}

/// The joint-space check of `setpoints`, `h` seconds apart, from `start` (joint
/// angles; else the arm's rest posture, relaxed onto the first setpoint). `progress`
/// is called once per setpoint.
pub fn check(
    arm: &Arm,
    setpoints: &[Setpoint],
    h: f64,
    start: Option<&[f64]>,
    mut progress: impl FnMut(),
) -> Report {
    let n = arm.chain.dof();
    let rest = DVector::from_column_slice(&arm.rest);
    let mut report = Report {
        margin: vec![f64::INFINITY; n],
        peaks: vec![[Peak::default(); 3]; n],
        sigma_min: (f64::INFINITY, 0.0),
        ..Report::default()
    };
    let Some(first) = setpoints.first() else {
        return report;
    };
    let mut q = match start {
        Some(q) => DVector::from_column_slice(q),
        None => {
            // Relax from rest onto the first setpoint, the posture near rest.
            let target = isometry(first);
            let mut q = rest.clone();
            for _ in 0..200 {
                q = arm.chain.inverse(&target, &q, &rest, 0.2, 50).q;
            }
            q
        }
    };
    let mut previous = isometry(first);
    for sp in setpoints {
        let target = isometry(sp);
        let travel = (target.translation.vector - previous.translation.vector).norm()
            + 0.1 * (target.rotation * previous.rotation.inverse()).angle();
        previous = target;
        let solution = arm
            .chain
            .inverse(&target, &q, &rest, NULL_SPACE_GAIN * travel, 30);
        let t = f64::from(sp.t);
        let out = solution.position_error > REACH_TOLERANCE.0
            || solution.orientation_error > REACH_TOLERANCE.1;
        if out {
            // The rest of the stream cannot run: nothing after this is measured.
            report.violations.push(Violation::Unreachable {
                t,
                distance: solution.position_error,
                angle: solution.orientation_error,
            });
            break;
        } else {
            report.ik_error.0 = report.ik_error.0.max(solution.position_error);
            report.ik_error.1 = report.ik_error.1.max(solution.orientation_error);
        }
        if solution.sigma_min < report.sigma_min.0 {
            report.sigma_min = (solution.sigma_min, t);
        }
        q = solution.q;
        report.q.push(q.clone());
        report.t.push(t);
        progress();
    }
    limits(arm, h, &mut report);
    report
}

/// Ticks between the joint angles of the finite differences of velocity,
/// acceleration and jerk. At one tick apart the `f32` rounding of the setpoints
/// (about 1e-7 of a metre or of a quaternion component), put through the inverse
/// Jacobian, alone gives joint jerks of thousands of rad/s^3 near a Panda's wrist
/// singularity (RAIL REACHING u06_d01 in u06_d02's scene: up to 7,083 rad/s^3 at
/// t = 5.49 s on joint 4, alternating in sign from tick to tick, while the tool's jerk
/// is below 1,000 m/s^3); differences 2 and 3 ticks apart divide that rounding's
/// share by 4 and 27. (libfranka low-pass filters commands at 100 Hz by default for
/// the same reason.)
pub const RATE_SPACING: [usize; 3] = [1, 2, 3];

/// Joint ranges and rates of the solved stream.
fn limits(arm: &Arm, h: f64, report: &mut Report) {
    let steps = report.q.len();
    for (i, limit) in arm.joints.iter().enumerate() {
        // The first violation of each kind of each joint.
        let (mut position_seen, mut rate_seen) = (false, [false; 3]);
        // At rest before the first and after the last setpoint.
        let mut series: Vec<f64> = Vec::with_capacity(steps + 18);
        let q_at = |k: usize| {
            report
                .q
                .get(k)
                .and_then(|q| q.get(i))
                .copied()
                .unwrap_or(0.0)
        };
        let time_at = |k: usize| report.t.get(k).copied().unwrap_or(0.0);
        let pad = 3 * RATE_SPACING[2];
        series.extend(std::iter::repeat_n(q_at(0), pad));
        series.extend((0..steps).map(q_at));
        series.extend(std::iter::repeat_n(q_at(steps.saturating_sub(1)), pad));
        for k in 0..steps {
            let v = q_at(k);
            report.margin[i] = report.margin[i].min(v - limit.lower).min(limit.upper - v);
            if !(position_seen || v >= limit.lower && v <= limit.upper) {
                position_seen = true;
                report.violations.push(Violation::Position {
                    t: time_at(k),
                    joint: i,
                    value: v,
                    lower: limit.lower,
                    upper: limit.upper,
                });
            }
        }
        for order in 0..3 {
            let spacing = RATE_SPACING[order];
            let mut diff = series.clone();
            for _ in 0..=order {
                diff = diff
                    .iter()
                    .zip(diff.iter().skip(spacing))
                    .map(|(a, b)| (b - a) / (spacing as f64 * h))
                    .collect();
            }
            let bound = [limit.velocity, limit.acceleration, limit.jerk][order];
            // diff[m] spans series indices m..=m + (order + 1) spacing: the setpoint
            // at its middle (clamped to the stream).
            for (m, &value) in diff.iter().enumerate() {
                let k = (m + (order + 1) * spacing / 2)
                    .saturating_sub(pad)
                    .min(steps.saturating_sub(1));
                let ratio = value.abs() / bound;
                let peak = &mut report.peaks[i][order];
                if ratio > peak.ratio {
                    *peak = Peak {
                        value: value.abs(),
                        t: time_at(k),
                        ratio,
                    };
                }
                if ratio > 1.0 && !rate_seen[order] {
                    rate_seen[order] = true;
                    report.violations.push(Violation::Rate {
                        t: time_at(k),
                        joint: i,
                        order: order as u8 + 1,
                        value: value.abs(),
                        limit: bound,
                    });
                }
            }
        }
    }
}

/// Options of the joint-space check of `adapt --robot` and `check`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JointCheck {
    /// Skip it (`adapt --no-check`).
    pub skip: bool,
    /// The arm's current joints (`--start-joints`), else its rest posture.
    pub start_joints: Option<Vec<f64>>,
}

/// Most streams [`fit`] checks (the first, then two candidates a round).
pub const FIT_ATTEMPTS: usize = 9;

/// A stream fitted into an arm's joint limits.
#[derive(Clone, Debug)]
pub struct Fitted {
    /// The scaling that passed (the given one, or slowed).
    pub scaling: crate::pipeline::Scaling,
    /// The check of its stream at the control rate.
    pub report: Report,
    /// The time dilation applied to all limits at once (1: none; the caps of one
    /// order alone may have been lowered before, see [`fit`]).
    pub dilation: f64,
}

/// `limits` for a motion `s` times as fast (`s < 1`: slower): speeds times `s`,
/// accelerations `s^2`, jerks `s^3`.
pub fn dilate(limits: &teachonce_core::TimeLimits, s: f32) -> teachonce_core::TimeLimits {
    teachonce_core::TimeLimits {
        max_speed: limits.max_speed * s,
        max_acceleration: limits.max_acceleration * s * s,
        max_angular_speed: limits.max_angular_speed * s,
        max_angular_acceleration: limits.max_angular_acceleration * s * s,
        max_jerk: limits.max_jerk * s * s * s,
        max_angular_jerk: limits.max_angular_jerk * s * s * s,
        blend_time: limits.blend_time,
    }
}

/// The time-scaled stream of `adapted` at the control rate, slowed until every
/// joint rate of `arm` holds, at most [`FIT_ATTEMPTS`] checks of a candidate. A
/// joint rate over its limit comes from the tool's rate of that order (lowered by
/// lowering those caps alone: the speed caps for joint velocity, the acceleration
/// caps for joint acceleration, the jerk caps for joint jerk) or, near a
/// singularity, from the tool's speed (`J^-1 (x'' - J' q')`: lowered only by
/// slowing all of the motion, [`dilate`]). So each round checks both: the caps of
/// each order that was over, lowered to what the stream reached of that order
/// ([`cartesian_peaks`]: a cap that did not bind, like the blended stop at a path's
/// end, would change nothing) times the ratio it was over by, and the time
/// dilation the check measured; it keeps the shorter passing one, else one that
/// slowing cannot help (out of reach, a joint's range), else the one closer to
/// passing. `progress` is called once per setpoint checked. Returns the
/// last stream kept; the caller decides what a remaining violation (out of reach,
/// a joint range, a joint rate) means.
pub fn fit(
    adapted: &teachonce_core::Adapted<
        '_,
        { crate::format::program_file::MAX_SAMPLES },
        { crate::format::program_file::MAX_FRAMES },
        { crate::format::program_file::MAX_SEGMENTS },
    >,
    scaling: &crate::pipeline::Scaling,
    arm: &Arm,
    start: Option<&[f64]>,
    mut progress: impl FnMut(),
) -> Result<(Fitted, Vec<Setpoint>), teachonce_core::TimeScaleError> {
    let h = 1.0 / f64::from(scaling.control_rate_hz);
    let mut try_scaling = |current: crate::pipeline::Scaling, dilation: f64| {
        let stream = crate::pipeline::setpoints(
            adapted,
            Some(f64::from(current.control_rate_hz)),
            Some(&current),
        )?;
        let report = check(arm, &stream, h, start, &mut progress);
        Ok::<_, teachonce_core::TimeScaleError>((
            Fitted {
                scaling: current,
                report,
                dilation,
            },
            stream,
        ))
    };
    let rates_only = |f: &Fitted| {
        f.report
            .violations
            .iter()
            .all(|v| matches!(v, Violation::Rate { .. }))
    };
    let mut kept = try_scaling(*scaling, 1.0)?;
    let mut attempts = 1;
    while !kept.0.report.passed() && rates_only(&kept.0) && attempts + 2 <= FIT_ATTEMPTS {
        attempts += 2;
        let (fitted, stream) = &kept;
        let limits = fitted.scaling.limits(adapted.program())?;
        let reached = cartesian_peaks(stream, h).map(|v| v as f32);
        let over = |order: usize| {
            fitted
                .report
                .peaks
                .iter()
                .map(|p| p[order].ratio)
                .fold(0.0f64, f64::max)
        };
        // A little more than measured: joint rates are not linear in the caps.
        let lowered = |order: usize, cap: f32, reached: f32| {
            let ratio = over(order);
            if ratio > 1.0 {
                cap.min(reached) * (0.97 / ratio) as f32
            } else {
                cap
            }
        };
        let replanned = crate::pipeline::Scaling {
            caps: teachonce_core::TimeLimits {
                max_speed: lowered(0, limits.max_speed, reached[0]),
                max_acceleration: lowered(1, limits.max_acceleration, reached[1]),
                max_jerk: lowered(2, limits.max_jerk, reached[2]),
                max_angular_speed: lowered(0, limits.max_angular_speed, reached[3]),
                max_angular_acceleration: lowered(1, limits.max_angular_acceleration, reached[4]),
                max_angular_jerk: lowered(2, limits.max_angular_jerk, reached[5]),
                blend_time: limits.blend_time,
            },
            ..fitted.scaling
        };
        let step = (fitted.report.dilation() * 0.97) as f32;
        let dilated = crate::pipeline::Scaling {
            caps: dilate(&limits, step),
            ..fitted.scaling
        };
        let dilation = fitted.dilation * f64::from(step);
        let a = try_scaling(replanned, fitted.dilation)?;
        let b = try_scaling(dilated, dilation)?;
        let duration = |s: &[Setpoint]| s.last().map_or(0.0, |p| p.t);
        kept = match (a.0.report.passed(), b.0.report.passed()) {
            (true, true) if duration(&a.1) <= duration(&b.1) => a,
            (true, true) | (false, true) => b,
            (true, false) => a,
            // Out of reach or out of a joint's range once slower: that is what
            // blocks the motion (no slowing helps), say it.
            (false, false) if !rates_only(&a.0) => a,
            (false, false) if !rates_only(&b.0) => b,
            (false, false) if a.0.report.dilation() >= b.0.report.dilation() => a,
            (false, false) => b,
        };
    }
    Ok(kept)
}

/// `limits` in the order of [`cartesian_peaks`].
pub fn cartesian_limits(limits: &teachonce_core::TimeLimits) -> [f64; 6] {
    [
        limits.max_speed,
        limits.max_acceleration,
        limits.max_jerk,
        limits.max_angular_speed,
        limits.max_angular_acceleration,
        limits.max_angular_jerk,
    ]
    .map(f64::from)
}

/// The largest finite differences of `stream`, `h` seconds apart, as an arm's
/// controller computes them from consecutive commands: linear speed, acceleration,
/// jerk (m/s, m/s², m/s³), then angular (rad/s, rad/s², rad/s³; the angular
/// velocity in the base frame from each pair of orientations).
pub fn cartesian_peaks(stream: &[Setpoint], h: f64) -> [f64; 6] {
    let poses: Vec<Isometry3<f64>> = stream.iter().map(isometry).collect();
    let v: Vec<Vector3<f64>> = poses
        .windows(2)
        .map(|w| (w[1].translation.vector - w[0].translation.vector) / h)
        .collect();
    let w: Vec<Vector3<f64>> = poses
        .windows(2)
        .map(|w| (w[1].rotation * w[0].rotation.inverse()).scaled_axis() / h)
        .collect();
    let diff = |x: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
        x.windows(2).map(|w| (w[1] - w[0]) / h).collect()
    };
    let (a, alpha) = (diff(&v), diff(&w));
    let peak = |x: &[Vector3<f64>]| x.iter().map(Vector3::norm).fold(0.0, f64::max);
    [
        peak(&v),
        peak(&a),
        peak(&diff(&a)),
        peak(&w),
        peak(&alpha),
        peak(&diff(&alpha)),
    ]
}

/// One line for a fitted stream: the Cartesian caps it passed within, and the time
/// dilation if one was needed.
pub fn fitted_line(fitted: &Fitted, arm: &Arm) -> String {
    let l = &fitted.scaling.caps;
    format!(
        "joint check ({}): {} within {:.3} m/s, {:.3} m/s^2, {:.0} m/s^3, {:.3} rad/s, {:.3} rad/s^2, {:.0} rad/s^3{}",
        arm.name,
        if fitted.report.passed() { "passed" } else { "failed" },
        l.max_speed,
        l.max_acceleration,
        l.max_jerk,
        l.max_angular_speed,
        l.max_angular_acceleration,
        l.max_angular_jerk,
        if fitted.dilation < 1.0 {
            format!(" (time dilated x{:.3})", fitted.dilation)
        } else {
            String::new()
        }
    )
}

/// One line for the report's first violation ([`Report::first`]; `None` when it
/// passed): time, joint, value, limit and the fix; where the stream passes a
/// singularity ([`super::kinematics::SINGULAR_SIGMA`]) the fix says so, as no
/// slowing helps there.
pub fn describe(report: &Report, arm: &Arm) -> Option<String> {
    Some(violation_line(report.first()?, report, arm))
}

/// [`describe`] of one violation of `report`.
fn violation_line(v: &Violation, report: &Report, arm: &Arm) -> String {
    let (sigma, at) = report.sigma_min;
    let singular = (sigma < super::kinematics::SINGULAR_SIGMA).then(|| format!(
        "; the path passes a singularity of the arm (smallest singular value of the Jacobian {sigma:.4} at t = {at:.3} s); fix: move the scene's objects or the robot base so that the path avoids it, or adapt with --no-check to write it anyway"
    ));
    let joint_name = |j: usize| match arm.chain.joints.get(j) {
        Some(joint) if joint.name != format!("joint{}", j + 1) => {
            format!("joint {} ({})", j + 1, joint.name)
        }
        _ => format!("joint {}", j + 1),
    };
    match v {
        Violation::Unreachable { t, distance, angle } => format!(
            "t = {t:.3} s: the setpoint is out of the {} arm's reach: the closest pose found is {:.3} mm and {angle:.5} rad away{}",
            arm.name,
            distance * 1000.0,
            singular.as_deref().unwrap_or(
                "; fix: move the scene's objects closer to the robot base (or the robot), or adapt with --no-check to write it anyway"
            )
        ),
        Violation::Position {
            t,
            joint,
            value,
            lower,
            upper,
        } => format!(
            "t = {t:.3} s: {} at {value:.4} rad, outside its range {lower:.4}..{upper:.4} rad; fix: move the objects so that the tool need not turn as far, or give --start-joints in another posture",
            joint_name(*joint)
        ),
        Violation::Rate {
            t,
            joint,
            order,
            value,
            limit,
        } => {
            let (what, unit) = match order {
                1 => ("velocity", "rad/s"),
                2 => ("acceleration", "rad/s^2"),
                _ => ("jerk", "rad/s^3"),
            };
            format!(
                "t = {t:.3} s: {} {what} {value:.3} {unit} above its limit {limit} {unit}{}",
                joint_name(*joint),
                singular.clone().unwrap_or_else(|| format!(
                    "; fix: adapt with --robot {} (it slows the motion until the joint limits hold) or a lower --limit-scale",
                    arm.name
                ))
            )
        }
    }
}

/// The report's figures as lines: reach and IK accuracy, the joint-limit margin,
/// the joint rates against their limits, the closest approach to a singularity.
pub fn summary(report: &Report, arm: &Arm) -> Vec<String> {
    let mut lines = vec![format!(
        "{} setpoints solved for {} ({} joints); IK accuracy {:.1e} m, {:.1e} rad (forward kinematics of each solution against its setpoint)",
        report.q.len(),
        arm.name,
        arm.chain.dof(),
        report.ik_error.0,
        report.ik_error.1
    )];
    if let Some((j, m)) = report
        .margin
        .iter()
        .copied()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(&b.1))
    {
        lines.push(format!("joint-limit margin {m:.4} rad (joint {})", j + 1));
    }
    for (order, (what, unit)) in [
        ("velocity", "rad/s"),
        ("acceleration", "rad/s^2"),
        ("jerk", "rad/s^3"),
    ]
    .iter()
    .enumerate()
    {
        if let Some((j, p)) = report
            .peaks
            .iter()
            .enumerate()
            .map(|(j, p)| (j, p[order]))
            .max_by(|a, b| a.1.ratio.total_cmp(&b.1.ratio))
        {
            lines.push(format!(
                "peak joint {what} x{:.2} of its limit: joint {} {:.3} {unit} at t = {:.3} s",
                p.ratio,
                j + 1,
                p.value,
                p.t
            ));
        }
    }
    lines.push(format!(
        "closest to a singularity: smallest singular value of the Jacobian {:.4} at t = {:.3} s",
        report.sigma_min.0, report.sigma_min.1
    ));
    lines
}

/// The report as JSON (`--json`).
pub fn json(report: &Report, arm: &Arm, dilation: f64) -> serde_json::Value {
    let peaks: Vec<_> = report
        .peaks
        .iter()
        .map(|p| {
            serde_json::json!({
                "velocity": p[0].value, "velocity_ratio": p[0].ratio,
                "acceleration": p[1].value, "acceleration_ratio": p[1].ratio,
                "jerk": p[2].value, "jerk_ratio": p[2].ratio,
            })
        })
        .collect();
    serde_json::json!({
        "robot": arm.name,
        "passed": report.passed(),
        "violations": report.violations.iter().map(|v| violation_line(v, report, arm)).collect::<Vec<_>>(),
        "setpoints": report.q.len(),
        "joint_margin_rad": report.margin,
        "joint_peaks": peaks,
        "sigma_min": report.sigma_min.0,
        "sigma_min_t": report.sigma_min.1,
        "ik_position_error_m": report.ik_error.0,
        "ik_orientation_error_rad": report.ik_error.1,
        "dilation": dilation,
    })
}

/// Refuses `--start-joints` of the wrong length or outside the arm's ranges.
pub fn check_start_joints(start: Option<&[f64]>, arm: &Arm) -> crate::error::CliResult<()> {
    let Some(q) = start else {
        return Ok(());
    };
    if q.len() != arm.chain.dof() {
        return Err(crate::error::CliError(format!(
            "--start-joints: {} values for the {} arm's {} joints; fix: give one angle (rad) per joint, base first, comma-separated",
            q.len(),
            arm.name,
            arm.chain.dof()
        )));
    }
    for (i, (v, l)) in q.iter().zip(&arm.joints).enumerate() {
        if !(*v >= l.lower && *v <= l.upper) {
            return Err(crate::error::CliError(format!(
                "--start-joints: joint {} at {v} rad is outside its range {}..{} rad; fix: give the arm's current joint angles in radians",
                i + 1,
                l.lower,
                l.upper
            )));
        }
    }
    Ok(())
}
