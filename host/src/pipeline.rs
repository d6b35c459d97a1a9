//! From files to the core and back, as every command does it: learn from a
//! demonstration and its scene, read a new scene, adapt, take the setpoints and
//! measure the motion.

use std::path::{Path, PathBuf};

use teachonce_core::behavior::{
    chosen_objects as core_chosen_objects, Machine, Match, MatchConfig, Rule,
};
use teachonce_core::method::program::Name;
use teachonce_core::{
    adapt, condition, learn, AdaptConfig, Adapted, ConditionConfig, ConditionReport, LearnConfig,
    Limit, MotionMeter, MotionStats, Pose, ScaleStatus, Setpoint, TimeLimits, TimeScaleError,
    TimeScaler, LOOKAHEAD,
};

use crate::convert::{demo_samples, pose_f32, scene_objects};
use crate::error::{CliError, CliResult};
use crate::explain::{explain_adapt, explain_learn};
use crate::format::adapted_csv::OutRow;
use crate::format::demo_csv::{read_demo, Demo};
use crate::format::program_file::{
    empty_program, program_bytes, HostDescriptor, HostProgram, HostResources, ProgramNotes,
    MAX_FRAMES, MAX_SAMPLES, MAX_SEGMENTS,
};
use crate::format::scene::{read_scene, SceneFile};
use crate::plausibility::{
    check_demo, check_objects_approached, check_scene_units, check_start, located, Warning,
};

/// Learning options shared by `learn` and `demo`.
#[derive(Clone, Debug, Default)]
pub struct LearnOptions {
    /// Overrides the `d_max` rule (metres).
    pub d_max: Option<f64>,
    /// Overrides the `d_blend` rule (metres).
    pub d_blend: Option<f64>,
    /// Overrides the core (multiple of each object's radius) that stays rigid with it.
    pub core_scale: Option<f64>,
    /// Learn the recording as it is (no merging of repeats, no smoothing).
    pub no_condition: bool,
    /// Overrides how far conditioning may move a position (millimetres).
    pub condition_tolerance_mm: Option<f64>,
    /// Overrides how far conditioning may turn an orientation (radians).
    pub condition_tolerance_rad: Option<f64>,
    /// Overrides the spacing conditioning thins a dense recording to (milliseconds).
    pub condition_min_step_ms: Option<f64>,
    /// Names of scene objects whose frames take only an object of that name.
    pub require_name: Vec<String>,
}

impl LearnOptions {
    /// The conditioning these options ask for.
    pub fn condition_config(&self) -> ConditionConfig {
        if self.no_condition {
            return ConditionConfig::DISABLED;
        }
        let default = ConditionConfig::default();
        ConditionConfig {
            position_tolerance: self
                .condition_tolerance_mm
                .map_or(default.position_tolerance, |mm| (mm * 1e-3) as f32),
            orientation_tolerance: self
                .condition_tolerance_rad
                .map_or(default.orientation_tolerance, |rad| rad as f32),
            min_step: self
                .condition_min_step_ms
                .map_or(default.min_step, |ms| (ms * 1e-3) as f32),
            ..default
        }
    }
}

/// What `learn` produced.
pub struct Learned {
    /// The program.
    pub program: Box<HostProgram>,
    /// The container bytes written.
    pub bytes: Vec<u8>,
    /// What conditioning changed in the recording (also in the file's notes).
    pub condition: ConditionReport,
    /// The behavior's resources (also in the file's notes).
    pub resources: HostResources,
    /// What looks wrong with the inputs (printed as warnings; errors under `--strict`).
    pub warnings: Vec<Warning>,
}

/// The plausibility checks of a scene's own values (units).
pub fn scene_warnings(path: &Path, scene: &SceneFile) -> Vec<Warning> {
    let positions = scene
        .start
        .iter()
        .map(|s| ("start", s.position.map(|v| v as f32)))
        .chain(
            scene
                .objects
                .iter()
                .map(|o| (o.name.as_str(), o.pose.position.map(|v| v as f32))),
        );
    let radii = scene
        .objects
        .iter()
        .map(|o| (o.name.as_str(), o.radius as f32));
    located(path, check_scene_units(positions, radii)).collect()
}

/// Reads a demonstration and its scene and learns a program (no output written).
pub fn learn_files(
    demo_path: &Path,
    scene_path: &Path,
    options: &LearnOptions,
) -> CliResult<Learned> {
    let demo = read_demo(demo_path).map_err(CliError::from_display)?;
    let scene = read_scene(scene_path).map_err(CliError::from_display)?;
    learn_parsed(&demo, demo_path, &scene, scene_path, options)
}

/// Learns from already parsed files (`eval` learns each file once this way).
pub fn learn_parsed(
    demo: &Demo,
    demo_path: &Path,
    scene: &SceneFile,
    scene_path: &Path,
    options: &LearnOptions,
) -> CliResult<Learned> {
    if demo.rows.len() > MAX_SAMPLES {
        return Err(explain_learn(
            teachonce_core::Error::TooManySamples {
                capacity: MAX_SAMPLES,
            },
            demo_path,
            demo,
            scene_path,
            scene,
        ));
    }
    // Conditioning refuses a bad clock naming the recording's own sample index,
    // so its errors map to CSV lines like learning's.
    let mut samples = demo_samples(demo);
    let line_of = |j: usize| demo.rows.get(j).map_or(0, |r| r.line);
    let mut warnings: Vec<Warning> = located(demo_path, check_demo(&samples, line_of)).collect();
    warnings.extend(scene_warnings(scene_path, scene));
    if let (Some(first), Some(start)) = (samples.first(), &scene.start) {
        warnings.extend(located(scene_path, check_start(first, &pose_f32(start))));
    }
    let recording = samples.clone();
    let report = condition(&mut samples, &options.condition_config())
        .map_err(|e| explain_learn(e, demo_path, demo, scene_path, scene))?;
    samples.truncate(report.samples_out as usize);
    let objects = scene_objects(scene_path, scene)?;
    let config = LearnConfig {
        d_max: options.d_max.map(|v| v as f32),
        d_blend: options.d_blend.map(|v| v as f32),
        core_scale: options
            .core_scale
            .map_or(LearnConfig::default().core_scale, |v| v as f32),
        ..LearnConfig::default()
    };
    let mut program = empty_program();
    learn(&samples, &objects, &config, &mut program)
        .map_err(|e| explain_learn(e, demo_path, demo, scene_path, scene))?;
    program.set_has_gripper(demo.has_gripper);
    warnings.extend(located(
        scene_path,
        check_objects_approached(&recording, program.frames(), program.segments()),
    ));
    let mut resources = HostResources::of(&*program)
        .map_err(|e| explain_learn(e, demo_path, demo, scene_path, scene))?;
    require_names(&mut resources, &options.require_name)?;
    let notes = ProgramNotes {
        condition: (!options.no_condition).then_some(report),
        behavior: Some(resources.clone()),
    };
    let bytes = program_bytes(&program, &notes)?;
    Ok(Learned {
        program,
        bytes,
        condition: report,
        resources,
        warnings,
    })
}

/// Sets `name_required` on the frames of the objects named in `names`.
fn require_names(resources: &mut HostResources, names: &[String]) -> CliResult<()> {
    for wanted in names {
        let need = resources
            .objects
            .iter_mut()
            .find(|n| n.name == wanted.as_str());
        match need {
            Some(need) => need.name_required = true,
            None => {
                let known: Vec<&str> = resources.objects.iter().map(|n| n.name.as_str()).collect();
                return Err(CliError(format!(
                    "--require-name {wanted}: no object of the demonstration's scene has that name (its objects: {}); fix: pass one of those names",
                    known.join(", ")
                )));
            }
        }
    }
    Ok(())
}

/// The behavior of the program read from `path` with its `notes`, named by the
/// file's stem.
pub fn behavior_of(
    path: &Path,
    program: &HostProgram,
    notes: &ProgramNotes,
) -> CliResult<HostDescriptor> {
    let name = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    notes
        .resources(program)
        .and_then(|r| descriptor(&name, program, r))
        .map_err(|e| {
            CliError(format!(
                "{}: the program's behavior cannot be made ({e}); fix: re-run `teachonce learn`",
                path.display()
            ))
        })
}

/// The behavior of `program` under `name` (cut to the 15 bytes a name holds) with
/// its stored `resources`.
fn descriptor(
    name: &str,
    program: &HostProgram,
    resources: HostResources,
) -> Result<HostDescriptor, teachonce_core::Error> {
    let mut short = Name::new();
    for c in name.chars() {
        if short.push(c).is_err() {
            break;
        }
    }
    Ok(HostDescriptor {
        name: short,
        resources,
        machine: Machine::of(program)?,
    })
}

/// Reproduction options shared by `adapt`, `inspect`, `plot`, `demo`, `eval`.
#[derive(Clone, Debug, Default)]
pub struct AdaptOptions {
    /// Model and blend.
    pub config: AdaptConfig,
    /// Output rate in Hz; `None`: one row per demonstrated sample.
    pub rate: Option<f64>,
    /// Refuse a scene object of a kind the program does not use (else ignored).
    pub strict_objects: bool,
    /// Time scaling; `None`: the demonstrated timing.
    pub scaling: Option<Scaling>,
    /// The joint-space check with a robot profile (`--robot`).
    pub joint_check: crate::robot::check::JointCheck,
}

/// The device's default control rate, Hz: the rate the host plans time scaling at.
pub const DEFAULT_CONTROL_RATE_HZ: f32 = 1000.0;

/// How the adapted path is retimed: planned at the control rate (as the device
/// does), within the demonstration's own peaks capped by `caps` (the device's rule,
/// `teachonce_core::device::device_time_limits`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scaling {
    /// Caps over the demonstration's peaks ([`TimeLimits::UNLIMITED`]: the peaks).
    pub caps: TimeLimits,
    /// Control rate, Hz.
    pub control_rate_hz: f32,
    /// The arm (`--robot`): its limits are in `caps`; `adapt` checks the result in
    /// its joint space.
    pub robot: Option<crate::robot::RobotProfile>,
}

impl Default for Scaling {
    fn default() -> Self {
        Scaling {
            caps: TimeLimits::UNLIMITED,
            control_rate_hz: DEFAULT_CONTROL_RATE_HZ,
            robot: None,
        }
    }
}

impl Scaling {
    /// What a device with `limits` running at `control_rate_hz` scales to (its speed
    /// and acceleration, linear and angular, cap the demonstration's peaks): `adapt`
    /// with this scaling writes what the device's telemetry sends.
    pub fn device(limits: &teachonce_core::wire::Limits, control_rate_hz: f32) -> Self {
        Scaling {
            caps: teachonce_core::device::device_caps(limits),
            control_rate_hz,
            robot: None,
        }
    }

    /// The limits for `program`: its peaks at the control rate, capped.
    pub fn limits(&self, program: &HostProgram) -> Result<TimeLimits, TimeScaleError> {
        Ok(TimeLimits::from_demonstration(program, self.control_rate_hz)?.capped_by(&self.caps))
    }
}

/// Control ticks per output row for `--rate` at `control_rate_hz`: the rate must
/// divide the control rate (the device's telemetry is every n-th tick).
pub fn ticks_per_row(control_rate_hz: f32, rate: f64) -> CliResult<usize> {
    let every = f64::from(control_rate_hz) / rate;
    if every >= 1.0 && every.fract() == 0.0 && every <= f64::from(u16::MAX) {
        Ok(every as usize)
    } else {
        Err(CliError(format!(
            "--rate {rate}: must divide the control rate of {control_rate_hz} Hz (time scaling plans every control tick and writes every n-th, as the device's telemetry); fix: e.g. --rate 100, or --control-rate, or --no-time-scaling"
        )))
    }
}

/// A scene file read, its objects matched to a program's frames.
pub struct NewScene {
    /// Path, for messages.
    pub path: PathBuf,
    /// As read.
    pub file: SceneFile,
    /// Robot start pose (the scene's `start`, else the demonstration's own start).
    pub start: Pose,
    /// The objects the frames took ([`chosen_objects`]).
    pub objects: Vec<teachonce_core::SceneObject>,
}

/// How a frame got its object, as the notes and `select` say it.
pub fn rule_text(rule: Rule) -> &'static str {
    match rule {
        Rule::Latched => "latched",
        Rule::Name => "by name",
        Rule::Only => "the only one of its kind",
        Rule::Relations => "by the demonstrated distances between the frames",
        Rule::Missing => "missing",
    }
}

/// The note for a scene object no frame of `user` (e.g. `the program`) uses.
pub fn ignored_note(scene_path: &Path, object: &teachonce_core::SceneObject, user: &str) -> String {
    format!(
        "{}: object `{}` (kind `{}`) is not used by {user} (ignored)",
        scene_path.display(),
        object.name,
        object.kind
    )
}

/// The notes for the frames that had several candidates.
fn choice_notes(
    scene_path: &Path,
    resources: &HostResources,
    matched: &Match<MAX_FRAMES>,
    objects: &[teachonce_core::SceneObject],
) -> Vec<String> {
    resources
        .objects
        .iter()
        .zip(&matched.choices)
        .filter(|(_, c)| c.candidates > 1)
        .filter_map(|(need, c)| {
            let object = objects.get(usize::from(c.object?))?;
            Some(format!(
                "{}: f_{} `{}` takes object `{}` of {} candidates of kind `{}` ({})",
                scene_path.display(),
                need.frame,
                need.name,
                object.name,
                c.candidates,
                need.kind,
                rule_text(c.rule)
            ))
        })
        .collect()
}

/// The objects the frames of `resources` take in `scene`, in frame order, each
/// renamed to its frame's name, and the match: the core's rule, the device's too
/// ([`core_chosen_objects`]).
pub fn chosen_objects(
    resources: &HostResources,
    scene: &[teachonce_core::SceneObject],
    strict_objects: bool,
) -> Result<(Match<MAX_FRAMES>, Vec<teachonce_core::SceneObject>), teachonce_core::Error> {
    let config = MatchConfig {
        strict: strict_objects,
        ..MatchConfig::default()
    };
    let (matched, objects) = core_chosen_objects::<_, _, MAX_FRAMES>(resources, scene, &config)?;
    Ok((matched, objects.into_iter().collect()))
}

/// Reads a new scene for `program` and matches its objects to the frames of
/// `resources` ([`new_scene`]), the notes on stderr.
pub fn read_new_scene(
    path: &Path,
    program: &HostProgram,
    resources: &HostResources,
    strict_objects: bool,
) -> CliResult<NewScene> {
    let file = read_scene(path).map_err(CliError::from_display)?;
    let (scene, notes) = new_scene(path, file, program, resources, strict_objects)?;
    for note in notes {
        eprintln!("teachonce: note: {note}");
    }
    Ok(scene)
}

/// Matches the objects of a scene `file` read (`path` names it in messages) to
/// the frames of `resources` (the core's [`core_chosen_objects`]): objects of other kinds
/// are ignored (a note each) or, with `strict_objects`, refused; the choice among
/// several candidates is noted. Returns the scene and the notes.
pub fn new_scene(
    path: &Path,
    file: SceneFile,
    program: &HostProgram,
    resources: &HostResources,
    strict_objects: bool,
) -> CliResult<(NewScene, Vec<String>)> {
    let all = scene_objects(path, &file)?;
    let (matched, objects) = chosen_objects(resources, &all, strict_objects)
        .map_err(|e| explain_adapt(e, program, path, &file))?;
    let mut notes: Vec<String> = Match::ignored(resources, &all)
        .map(|(_, o)| ignored_note(path, o, "the program"))
        .collect();
    notes.extend(choice_notes(path, resources, &matched, &all));
    for (need, c) in resources.objects.iter().zip(&matched.choices) {
        let others: Vec<&str> = all
            .iter()
            .filter(|o| o.kind == need.kind)
            .map(|o| o.name.as_str())
            .collect();
        if c.object.is_none() && need.name_required && !others.is_empty() {
            return Err(CliError(format!(
                "{}: objects: no object named `{}` for f_{} (the program requires the name; of kind `{}` there are only: {}); fix: name the object \"{}\" in the scene, or learn without --require-name {}",
                path.display(),
                need.name,
                need.frame,
                need.kind,
                others.join(", "),
                need.name,
                need.name
            )));
        }
    }
    let start = match &file.start {
        Some(p) => pose_f32(p),
        None => program
            .frames()
            .first()
            .map(|f| f.pose)
            .unwrap_or(Pose::IDENTITY),
    };
    Ok((
        NewScene {
            path: path.to_path_buf(),
            file,
            start,
            objects,
        },
        notes,
    ))
}

/// Adapts `program` to `scene`.
pub fn adapt_to<'p>(
    program: &'p HostProgram,
    scene: &NewScene,
    config: &AdaptConfig,
) -> CliResult<Adapted<'p, MAX_SAMPLES, MAX_FRAMES, MAX_SEGMENTS>> {
    adapt(program, &scene.start, &scene.objects, config)
        .map_err(|e| explain_adapt(e, program, &scene.path, &scene.file))
}

/// Why [`setpoints`] failed, with the fix: the adaptation's own errors as
/// [`explain_adapt`] says them, time scaling's naming the option to change.
pub fn explain_scaling(
    e: TimeScaleError,
    program: &HostProgram,
    scene: &NewScene,
    scaling: Option<&Scaling>,
) -> CliError {
    let name = |limit: Limit| match limit {
        Limit::Speed => "--max-speed",
        Limit::Acceleration => "--max-acceleration",
        Limit::AngularSpeed => "--max-angular-speed",
        Limit::AngularAcceleration => "--max-angular-acceleration",
        Limit::Jerk => "--max-jerk",
        Limit::AngularJerk => "--max-angular-jerk",
        Limit::BlendTime => "the program's sample period",
    };
    let rate = scaling.map_or(DEFAULT_CONTROL_RATE_HZ, |s| s.control_rate_hz);
    CliError(match e {
        TimeScaleError::Path(e) => return explain_adapt(e, program, &scene.path, &scene.file),
        TimeScaleError::BadLimit { limit, value } => {
            format!("{} {value}: must be positive; fix: e.g. {} 1", name(limit), name(limit))
        }
        TimeScaleError::BadRate => format!(
            "--control-rate {rate}: must be a positive number of Hz; fix: e.g. --control-rate 1000"
        ),
        TimeScaleError::WindowTooShort { sample, .. } => format!(
            "time scaling: the samples around sample {sample} are less than about 4 control periods apart at {rate} Hz ({:.0} ms), too dense to brake between (a robot log recorded at the control rate); fix: learn it with the default --condition-min-step-ms 5 (thinning, within the conditioning's tolerances) or a larger one, at least {:.0} at this rate, or --no-time-scaling",
            4000.0 / rate,
            5000.0 / rate
        ),
        TimeScaleError::CannotSlowInTime { sample } => {
            format!("time scaling: cannot slow down in time for sample {sample}")
        }
        TimeScaleError::OutOfRange { .. } => format!(
            "{}: {e}; fix: give the scene in metres in the robot's base frame, or --no-time-scaling",
            scene.path.display()
        ),
    })
}

/// The output rows of an adaptation. Demonstrated timing: per demonstrated sample,
/// or resampled at `rate`. Time-scaled (`scaling`): the scaled stream at the control
/// rate, every `control / rate`-th tick and the last (what the device's telemetry
/// sends); without `rate`, one row per demonstrated sample at the time the scaled
/// stream passes it (interpolated between the two ticks around it; the demonstrated
/// time itself wherever nothing was slowed before).
pub fn setpoints(
    adapted: &Adapted<'_, MAX_SAMPLES, MAX_FRAMES, MAX_SEGMENTS>,
    rate: Option<f64>,
    scaling: Option<&Scaling>,
) -> Result<Vec<Setpoint>, TimeScaleError> {
    let blank = Setpoint {
        t: 0.0,
        pose: Pose::IDENTITY,
        gripper: 0.0,
        segment: 0,
    };
    if let Some(scaling) = scaling {
        return scaled_setpoints(adapted, rate, scaling);
    }
    match rate {
        None => {
            let mut out = vec![blank; adapted.len()];
            adapted.reproduce_into(&mut out)?;
            Ok(out)
        }
        Some(hz) => {
            let hz = hz as f32;
            let mut out = vec![blank; adapted.resample_len(hz)?];
            adapted.resample_into(hz, &mut out)?;
            Ok(out)
        }
    }
}

fn scaled_setpoints(
    adapted: &Adapted<'_, MAX_SAMPLES, MAX_FRAMES, MAX_SEGMENTS>,
    rate: Option<f64>,
    scaling: &Scaling,
) -> Result<Vec<Setpoint>, TimeScaleError> {
    let program = adapted.program();
    let control = scaling.control_rate_hz;
    let every = match rate {
        // The caller checked the rate ([`ticks_per_row`]); 1 is a safe fallback.
        Some(hz) => ticks_per_row(control, hz).unwrap_or(1),
        None => 0,
    };
    let mut scaler = TimeScaler::<LOOKAHEAD>::new(&scaling.limits(program)?, control)?;
    let mut out = Vec::new();
    let mut before: Option<(f32, f32)> = None; // (wall time, path time) of the last tick
    let mut next_sample = 0;
    // Whether a tick so far ran behind the demonstrated clock.
    let mut slowed = false;
    for k in 0.. {
        let tick = scaler.next(program, adapted.adaptation())?;
        let done = tick.status == ScaleStatus::Finished;
        slowed |= tick.status == ScaleStatus::Slowed;
        if every > 0 {
            if k % every == 0 || done {
                out.push(tick.setpoint);
            }
        } else {
            // The demonstrated samples this tick reached.
            while let Some(s) = program.samples().get(next_sample) {
                if s.sample.t > tick.path_time && !done {
                    break;
                }
                let mut row = adapted.sample(next_sample)?;
                row.t = match before {
                    _ if !slowed => row.t,
                    _ if done && next_sample + 1 == program.samples().len() => tick.setpoint.t,
                    None => row.t,
                    Some((t0, tau0)) => {
                        let span = tick.path_time - tau0;
                        let alpha = if span > 0.0 {
                            (row.t - tau0) / span
                        } else {
                            1.0
                        };
                        t0 + alpha * (tick.setpoint.t - t0)
                    }
                };
                out.push(row);
                next_sample += 1;
            }
        }
        if done {
            break;
        }
        before = Some((tick.setpoint.t, tick.path_time));
    }
    Ok(out)
}

/// Peaks of the demonstration (at its samples) and of the result as written.
pub fn motion_of(program: &HostProgram, rows: &[Setpoint]) -> (MotionStats, MotionStats) {
    let mut demo = MotionMeter::new();
    for s in program.samples() {
        demo.push(s.sample.t, &s.sample.pose);
    }
    let mut result = MotionMeter::new();
    for r in rows {
        result.push(r.t, &r.pose);
    }
    (demo.stats(), result.stats())
}

/// The time from the first row to the last, s.
pub fn duration_of(rows: &[Setpoint]) -> f32 {
    match (rows.first(), rows.last()) {
        (Some(a), Some(b)) => b.t - a.t,
        _ => 0.0,
    }
}

/// The duration of `rows` against the demonstration's, and how they were timed.
pub fn duration_line(
    program: &HostProgram,
    rows: &[Setpoint],
    scaling: Option<&Scaling>,
) -> String {
    let span = duration_of(rows);
    format!(
        "duration             {span:>9.3} s       (demonstration {:>8.3}, x{:.2}); {}",
        program.duration(),
        span / program.duration(),
        match scaling {
            Some(s) if s.caps == TimeLimits::UNLIMITED => format!(
                "time-scaled at {} Hz within the demonstration's peaks",
                s.control_rate_hz
            ),
            Some(s) => format!(
                "time-scaled at {} Hz within the demonstration's peaks and the --max-* caps",
                s.control_rate_hz
            ),
            None => "demonstrated timing".to_string(),
        }
    )
}

/// One line per quantity: result, demonstration, ratio.
pub fn motion_lines(demo: &MotionStats, result: &MotionStats) -> Vec<String> {
    let r = result.ratio_to(demo);
    vec![
        format!(
            "peak speed           {:>9.3} m/s     (demonstration {:>8.3}, x{:.2})",
            result.peak_speed, demo.peak_speed, r.peak_speed
        ),
        format!(
            "peak angular speed   {:>9.3} rad/s   (demonstration {:>8.3}, x{:.2})",
            result.peak_angular_speed, demo.peak_angular_speed, r.peak_angular_speed
        ),
        format!(
            "peak acceleration    {:>9.3} m/s^2   (demonstration {:>8.3}, x{:.2})",
            result.peak_acceleration, demo.peak_acceleration, r.peak_acceleration
        ),
        format!(
            "peak angular accel.  {:>9.3} rad/s^2 (demonstration {:>8.3}, x{:.2})",
            result.peak_angular_acceleration,
            demo.peak_angular_acceleration,
            r.peak_angular_acceleration
        ),
    ]
}

/// The rows of the adapted CSV for `setpoints` of `program`.
pub fn out_rows(program: &HostProgram, setpoints: &[Setpoint]) -> Vec<OutRow> {
    setpoints
        .iter()
        .map(|s| OutRow {
            t: s.t,
            position: s.pose.position,
            orientation_wxyz: s.pose.orientation,
            gripper: program.has_gripper().then_some(s.gripper),
            segment: u32::from(s.segment),
        })
        .collect()
}
