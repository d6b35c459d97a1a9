//! Conditioning of a recorded demonstration before it is learned: repeated samples
//! merged, jitter smoothed within a stated bound of the recording, the clock checked.
//!
//! Why: kinesthetic recorders sample a slower pose source and hold its last value
//! (RAIL: a 100 Hz recorder, a pose that changes every 2 or 3 samples, 62 % of all
//! samples repeats), so the finite differences of the raw recording alternate between
//! zero and two or three times the real speed, and its accelerations (50 to
//! 120 m/s² on RAIL) are those of no arm.
//!
//! The guarantee: every kept sample's conditioned position is within
//! [`ConditionConfig::position_tolerance`] of its recorded position and its
//! orientation within [`ConditionConfig::orientation_tolerance`] of its recorded
//! orientation (as computed in `f32`); every merged sample repeats the pose of the
//! kept sample before it, so every recorded pose is within the tolerances of a
//! conditioned sample (of the conditioned path). Gripper values, the times of
//! gripper switches and the first and last samples are kept bit for bit (the first
//! is `f_0`, the scene's start); other times stay or, for a pose that follows held
//! copies, move earlier by at most one recorder step.

use serde::{Deserialize, Serialize};

use super::learn::check_demo;
use super::pose::{angle_between, interpolate, lerp_point, slerp_short, Pose};
use crate::math;
use crate::{DemoSample, Error};

/// Most smoothing iterations a call may ask for (the size of the ring of recorded
/// samples the in-place smoothing keeps: `MAX_SMOOTHING_ITERATIONS * 36` bytes of
/// stack).
pub const MAX_SMOOTHING_ITERATIONS: u8 = 32;

/// Share of a tolerance a projection aims at, so that `f32` rounding of the
/// projected pose cannot leave it outside the tolerance.
const PROJECTION_SHARE: f32 = 0.999;

/// The default [`ConditionConfig::min_step`]: 5 ms, at most 200 Hz, a fifth of the
/// default 1 kHz control rate, so that the time scaler has path to brake in between
/// two samples (it refuses samples closer than about 4 control periods). RAIL's
/// 100 Hz recordings are not thinned.
pub const DEFAULT_MIN_STEP: f32 = 0.005;

/// Conditioning settings. `Default`: repeats merged, dense recordings thinned to
/// [`DEFAULT_MIN_STEP`], 1 mm and 0.01 rad tolerances, 8 smoothing iterations, gaps
/// above 0.1 s reported.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConditionConfig {
    /// Merge runs of identical samples (pose and gripper bits) into their first one.
    pub merge_repeats: bool,
    /// How far smoothing may move a sample's position from the recorded one, metres
    /// (0: positions unchanged).
    pub position_tolerance: f32,
    /// How far smoothing may turn a sample's orientation from the recorded one,
    /// radians (0: orientations unchanged).
    pub orientation_tolerance: f32,
    /// Smoothing sweeps, at most [`MAX_SMOOTHING_ITERATIONS`] (0: no smoothing).
    pub iterations: u8,
    /// Let smoothing move the time of a pose that follows merged copies of the one
    /// before it earlier, by at most one recorder step (the recording's mean clock
    /// step): the recorder may show a new pose one tick late.
    pub retime_held: bool,
    /// A step of the recorder's clock longer than this (seconds) is reported as a gap.
    pub max_gap: f32,
    /// Thin a dense recording to samples at least this far apart (seconds; 0: keep
    /// every sample), keeping a sample anyway where the path without it would leave
    /// the tolerances of the recording (see [`condition`], step 3).
    pub min_step: f32,
}

impl ConditionConfig {
    /// No merging, no smoothing: the demonstration stays as recorded (the clock is
    /// still checked and gaps still reported).
    pub const DISABLED: ConditionConfig = ConditionConfig {
        merge_repeats: false,
        position_tolerance: 0.0,
        orientation_tolerance: 0.0,
        iterations: 0,
        retime_held: false,
        max_gap: 0.1,
        min_step: 0.0,
    };

    fn check(&self) -> Result<(), Error> {
        let nonneg = |v: f32| v.is_finite() && v >= 0.0;
        let setting = if !nonneg(self.position_tolerance) {
            Some("position_tolerance")
        } else if !nonneg(self.orientation_tolerance) {
            Some("orientation_tolerance")
        } else if self.iterations > MAX_SMOOTHING_ITERATIONS {
            Some("iterations")
        } else if !(self.max_gap.is_finite() && self.max_gap > 0.0) {
            Some("max_gap")
        } else if !nonneg(self.min_step) {
            Some("min_step")
        } else {
            None
        };
        setting.map_or(Ok(()), |setting| Err(Error::BadConditionConfig { setting }))
    }
}

impl Default for ConditionConfig {
    fn default() -> Self {
        ConditionConfig {
            merge_repeats: true,
            position_tolerance: 1e-3,
            orientation_tolerance: 0.01,
            iterations: 8,
            retime_held: true,
            max_gap: 0.1,
            min_step: DEFAULT_MIN_STEP,
        }
    }
}

/// What conditioning changed. Sample indices are those of the recording.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConditionReport {
    /// Samples recorded.
    pub samples_in: u32,
    /// Samples kept: the conditioned demonstration is `demo[..samples_out]`.
    pub samples_out: u32,
    /// Samples merged into the sample before them (repeats). The samples thinned
    /// out of a dense recording are the rest, [`ConditionReport::thinned`].
    pub merged: u32,
    /// Largest distance of a conditioned position from its recorded one, metres.
    pub max_position_deviation: f32,
    /// Largest angle of a conditioned orientation from its recorded one, radians.
    pub max_orientation_deviation: f32,
    /// Largest shift of a time stamp (earlier; see [`ConditionConfig::retime_held`]),
    /// seconds.
    pub max_time_shift: f32,
    /// Clock steps longer than [`ConditionConfig::max_gap`].
    pub gaps: u32,
    /// The longest clock step, seconds (0 for a single sample).
    pub longest_step: f32,
    /// The sample that ends the longest clock step.
    pub longest_step_at: u32,
}

impl ConditionReport {
    /// Samples dropped by thinning ([`ConditionConfig::min_step`]).
    pub fn thinned(&self) -> u32 {
        self.samples_in
            .saturating_sub(self.samples_out)
            .saturating_sub(self.merged)
    }
}

/// Conditions a recorded demonstration in place; the result is
/// `demo[..report.samples_out]` (the rest is left in an unspecified state).
///
/// 1. Checks it as [`learn`](crate::learn) does (times finite and strictly
///    increasing: duplicate or backward times are refused with
///    [`Error::TimeNotIncreasing`] naming the sample, never reordered; poses valid;
///    gripper finite) and the settings ([`Error::BadConditionConfig`]); measures
///    the clock steps.
/// 2. Merges each run of samples with the bits of the previous sample's pose and
///    gripper into its first sample: a recorder that holds the last pose shows a new
///    pose at its first tick after the pose was taken, so the first time stamp is the
///    pose's (later copies are stale; on RAIL the first time stamps give 4 times
///    smaller velocity jumps than the runs' midpoints, 17 times smaller than their
///    ends). The recording's last sample is always kept (how long the demonstration
///    lasted), and so is every gripper change.
/// 3. Thins a dense recording (a robot log at its control rate): from each kept
///    sample, the samples less than [`ConditionConfig::min_step`] after it are
///    dropped when each of them lies within the tolerances of the chord (positions
///    linearly, orientations by slerp, at its time) from the kept sample to the
///    first one at least `min_step` later, as recorded; otherwise the first one
///    outside is kept. The chord never passes a gripper change (the sample where the
///    gripper changes is kept). A recording spaced at or above `min_step` is not
///    touched. Retiming (step 4) is skipped when samples were thinned: their spacing
///    is the thinning's, not a recorder holding a pose.
/// 4. Smooths positions and orientations: Gauss-Seidel sweeps that move each inner
///    sample to where the velocities on both sides of it would be equal (the point
///    of the chord between its neighbours at its time; for orientations the slerp),
///    then project it back into the tolerance ball around its recorded pose. A
///    pose that followed held copies may have been taken up to one recorder tick
///    before it showed (RAIL has a two-tick step of the pose shown after three
///    ticks, then the next step after one; smoothing moves 5 % of its new poses by
///    more than half a tick); its time moves to where its position lies along that
///    chord, within `[shown - recorder step, shown]` and after the midpoint to the
///    recorded time before it, so times stay strictly increasing. First and last
///    samples, gripper values and the times of gripper switches stay as they are.
///
/// Time O(n * iterations) (at most 32 sweeps), no allocation, stack
/// O([`MAX_SMOOTHING_ITERATIONS`]): the sweeps run as one pass with a wavefront, so
/// only the recorded values of the last `iterations` samples are kept aside.
pub fn condition(
    demo: &mut [DemoSample],
    config: &ConditionConfig,
) -> Result<ConditionReport, Error> {
    config.check()?;
    check_demo(demo)?;
    let too_many = Error::TooManySamples {
        capacity: u32::MAX as usize,
    };
    let samples_in = u32::try_from(demo.len()).map_err(|_| too_many)?;
    let mut report = ConditionReport {
        samples_in,
        samples_out: samples_in,
        ..ConditionReport::default()
    };
    measure_clock(demo, config.max_gap, &mut report);
    let recorder_step = match (demo.first(), demo.last()) {
        (Some(a), Some(b)) if samples_in > 1 => (b.t - a.t) / (samples_in - 1) as f32,
        _ => 0.0,
    };
    let merged = if config.merge_repeats {
        merge_repeats(demo)
    } else {
        demo.len()
    };
    report.merged = samples_in.saturating_sub(u32::try_from(merged).map_err(|_| too_many)?);
    let kept = match demo.get_mut(..merged) {
        Some(merged) if config.min_step > 0.0 => thin(merged, config, &mut report),
        _ => merged,
    };
    report.samples_out = u32::try_from(kept).map_err(|_| too_many)?;
    let smoothing = config.position_tolerance > 0.0 || config.orientation_tolerance > 0.0;
    let config = ConditionConfig {
        retime_held: config.retime_held && kept == merged,
        ..*config
    };
    if let (Some(kept), true) = (demo.get_mut(..kept), smoothing) {
        smooth(kept, &config, recorder_step, &mut report);
    }
    Ok(report)
}

fn measure_clock(demo: &[DemoSample], max_gap: f32, report: &mut ConditionReport) {
    for (at, pair) in demo.windows(2).enumerate() {
        if let [a, b] = pair {
            let step = b.t - a.t;
            if step > max_gap {
                report.gaps = report.gaps.saturating_add(1);
            }
            if step > report.longest_step {
                report.longest_step = step;
                report.longest_step_at = u32::try_from(at.saturating_add(1)).unwrap_or(u32::MAX);
            }
        }
    }
}

/// Compacts `demo` in place to its first sample, every sample that differs from its
/// predecessor in the recording, and the last sample; returns how many it kept.
fn merge_repeats(demo: &mut [DemoSample]) -> usize {
    let n = demo.len();
    let mut kept = 0usize;
    let mut previous: Option<DemoSample> = None;
    for j in 0..n {
        let Some(&sample) = demo.get(j) else {
            break;
        };
        let repeat = previous.is_some_and(|p| {
            p.pose.bits_eq(&sample.pose) && p.gripper.to_bits() == sample.gripper.to_bits()
        });
        if !repeat || j.saturating_add(1) == n {
            if let Some(slot) = demo.get_mut(kept) {
                *slot = sample;
            }
            kept = kept.saturating_add(1);
        }
        previous = Some(sample);
    }
    kept
}

/// Step 3 in place: compacts `demo` to the samples thinning keeps and returns how
/// many; the largest deviation of a dropped sample from its chord goes into the
/// report's maxima.
fn thin(demo: &mut [DemoSample], config: &ConditionConfig, report: &mut ConditionReport) -> usize {
    let n = demo.len();
    let Some(mut last) = demo.first().copied() else {
        return 0;
    };
    let (mut kept, mut j) = (1usize, 1usize);
    while j < n {
        // The chord's end: the first sample `min_step` after `last`, the last sample
        // or a gripper change, whichever comes first.
        let mut end = j;
        while end.saturating_add(1) < n
            && demo.get(end).is_some_and(|s| {
                s.t - last.t < config.min_step && s.gripper.to_bits() == last.gripper.to_bits()
            })
        {
            end = end.saturating_add(1);
        }
        let Some(&far) = demo.get(end) else {
            break;
        };
        // Keep the end, or the first sample the chord to it leaves the tolerances of.
        let (mut next, mut worst) = (end, (0.0f32, 0.0f32));
        for k in j..end {
            let Some(here) = demo.get(k) else {
                break;
            };
            match chord_deviation(&last, here, &far) {
                Some((d, a))
                    if d <= config.position_tolerance && a <= config.orientation_tolerance =>
                {
                    worst = (worst.0.max(d), worst.1.max(a));
                }
                _ => {
                    next = k;
                    break;
                }
            }
        }
        if next == end {
            report.max_position_deviation = report.max_position_deviation.max(worst.0);
            report.max_orientation_deviation = report.max_orientation_deviation.max(worst.1);
        }
        let Some(&sample) = demo.get(next) else {
            break;
        };
        if let Some(slot) = demo.get_mut(kept) {
            *slot = sample;
        }
        kept = kept.saturating_add(1);
        last = sample;
        j = next.saturating_add(1);
    }
    kept
}

/// How far `here` lies from the chord `a -> b` at its time (the pose the stream
/// interpolates there): distance and angle; `None` for a non-unit orientation.
fn chord_deviation(a: &DemoSample, here: &DemoSample, b: &DemoSample) -> Option<(f32, f32)> {
    let chord = interpolate(&a.pose, &b.pose, (here.t - a.t) / (b.t - a.t));
    Some((
        (here.pose.point() - chord.point()).norm(),
        angle_between(&here.pose.try_rotation().ok()?, &chord.try_rotation().ok()?),
    ))
}

/// What the smoothing keeps of a sample while its sweeps run: its recorded pose
/// and time, and the earliest time the pose may have been taken.
#[derive(Clone, Copy)]
struct Recorded {
    pose: Pose,
    t: f32,
    earliest: f32,
}

/// The smoothing sweeps of step 3, all in one pass: at step `i`, sweep `k`
/// (1-based) relaxes sample `i + 1 - k`, whose left neighbour sweep `k` relaxed at
/// step `i - 1` and whose right neighbour sweep `k - 1` relaxed just before; that is
/// the order of `k` whole Gauss-Seidel sweeps, so the result is theirs. Sample `j`'s
/// recorded values are set aside when sweep 1 overwrites them and needed until
/// sweep `iterations` relaxes it, `iterations - 1` steps later.
fn smooth(
    demo: &mut [DemoSample],
    config: &ConditionConfig,
    recorder_step: f32,
    report: &mut ConditionReport,
) {
    let sweeps = usize::from(config.iterations.min(MAX_SMOOTHING_ITERATIONS));
    let n = demo.len();
    let (Some(first), true) = (demo.first().copied(), sweeps > 0 && n >= 3) else {
        return;
    };
    let last_inner = n.saturating_sub(2);
    let mut ring = [Recorded {
        pose: first.pose,
        t: first.t,
        earliest: first.t,
    }; MAX_SMOOTHING_ITERATIONS as usize];
    for step in 1..last_inner.saturating_add(sweeps) {
        for sweep in 1..=sweeps {
            let Some(j) = step
                .saturating_add(1)
                .checked_sub(sweep)
                .filter(|j| *j >= 1)
            else {
                break;
            };
            if j > last_inner {
                continue;
            }
            let (Some(&before), Some(&here), Some(&after)) = (
                demo.get(j.saturating_sub(1)),
                demo.get(j),
                demo.get(j.saturating_add(1)),
            ) else {
                continue;
            };
            if sweep == 1 {
                // The recorded time of sample `j - 1` (sample 0 is never moved).
                let previous_t = if j == 1 {
                    first.t
                } else {
                    ring.get((j - 1) % sweeps).map_or(before.t, |r| r.t)
                };
                let held_before = here.t - previous_t > 1.5 * recorder_step;
                let switch = here.gripper.to_bits() != before.gripper.to_bits();
                let earliest =
                    if config.merge_repeats && config.retime_held && held_before && !switch {
                        (here.t - recorder_step).max(0.5 * (previous_t + here.t))
                    } else {
                        here.t
                    };
                if let Some(slot) = ring.get_mut(j % sweeps) {
                    *slot = Recorded {
                        pose: here.pose,
                        t: here.t,
                        earliest,
                    };
                }
            }
            let Some(recorded) = ring.get(j % sweeps).copied() else {
                continue;
            };
            let relaxed = relax(&before, &here, &after, &recorded, config);
            if sweep == sweeps {
                note_deviation(&relaxed, &recorded, report);
            }
            if let Some(sample) = demo.get_mut(j) {
                *sample = relaxed;
            }
        }
    }
}

/// `here` moved to the chord of its neighbours at its time, projected into the
/// tolerance balls around its recorded pose; then its time moved to where its
/// position lies along that chord, within `[earliest, recorded time]`.
fn relax(
    before: &DemoSample,
    here: &DemoSample,
    after: &DemoSample,
    recorded: &Recorded,
    config: &ConditionConfig,
) -> DemoSample {
    // Times strictly increase (checked, and retiming keeps each time within
    // `(previous recorded time, own recorded time]`), so the span is positive.
    let span = after.t - before.t;
    let share = (here.t - before.t) / span;
    let mut out = *here;
    let tolerance = config.position_tolerance;
    if tolerance > 0.0 {
        let origin = recorded.pose.point();
        let chord = lerp_point(&before.pose.point(), &after.pose.point(), share);
        let offset = chord - origin;
        let distance = math::norm(&offset);
        let projected = if distance > tolerance {
            origin + offset * (PROJECTION_SHARE * tolerance / distance)
        } else {
            chord
        };
        if math::norm(&(projected - origin)) <= tolerance {
            out.pose.position = [projected.x, projected.y, projected.z];
        }
    }
    let tolerance = config.orientation_tolerance;
    let rotations = (
        before.pose.try_rotation(),
        after.pose.try_rotation(),
        recorded.pose.try_rotation(),
    );
    if let (true, (Ok(q_before), Ok(q_after), Ok(q_recorded))) = (tolerance > 0.0, rotations) {
        let chord = slerp_short(&q_before, &q_after, share);
        let angle = angle_between(&q_recorded, &chord);
        let projected = if angle > tolerance {
            slerp_short(&q_recorded, &chord, PROJECTION_SHARE * tolerance / angle)
        } else {
            chord
        };
        if angle_between(&q_recorded, &projected) <= tolerance {
            // On the recorded quaternion's side, so that signs stay as recorded.
            let q = projected.coords;
            let q = if q.dot(&q_recorded.coords) < 0.0 {
                -q
            } else {
                q
            };
            out.pose.orientation = [q.w, q.x, q.y, q.z];
        }
    }
    if recorded.earliest < recorded.t {
        let chord = after.pose.point() - before.pose.point();
        let length2 = chord.norm_squared();
        if length2 > 0.0 {
            let along = (out.pose.point() - before.pose.point()).dot(&chord) / length2;
            let t = (before.t + along.clamp(0.0, 1.0) * span).clamp(recorded.earliest, recorded.t);
            // Strictly between the neighbours as they are now, whatever `f32` rounding
            // did to the bounds: so every sweep keeps the times increasing.
            if before.t < t && t < after.t {
                out.t = t;
            }
        }
    }
    out
}

fn note_deviation(sample: &DemoSample, recorded: &Recorded, report: &mut ConditionReport) {
    let distance = math::norm(&(sample.pose.point() - recorded.pose.point()));
    report.max_position_deviation = report.max_position_deviation.max(distance);
    if let (Ok(a), Ok(b)) = (sample.pose.try_rotation(), recorded.pose.try_rotation()) {
        let angle = angle_between(&a, &b);
        report.max_orientation_deviation = report.max_orientation_deviation.max(angle);
    }
    report.max_time_shift = report.max_time_shift.max(recorded.t - sample.t);
}
