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
use super::pose::{angle_between, lerp_point, slerp_short, Pose};
use crate::math;
use crate::{DemoSample, Error};

/// Most smoothing iterations a call may ask for (the size of the ring of recorded
/// samples the in-place smoothing keeps: `MAX_SMOOTHING_ITERATIONS * 36` bytes of
/// stack).
pub const MAX_SMOOTHING_ITERATIONS: u8 = 32;

/// Share of a tolerance a projection aims at, so that `f32` rounding of the
/// projected pose cannot leave it outside the tolerance.
const PROJECTION_SHARE: f32 = 0.999;

/// Conditioning settings. `Default`: repeats merged, 1 mm and 0.01 rad tolerances,
/// 8 smoothing iterations, gaps above 0.1 s reported.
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
    /// Samples merged into the sample before them (repeats).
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
/// 3. Smooths positions and orientations: Gauss-Seidel sweeps that move each inner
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
    let kept = if config.merge_repeats {
        merge_repeats(demo)
    } else {
        demo.len()
    };
    report.samples_out = u32::try_from(kept).map_err(|_| too_many)?;
    report.merged = samples_in.saturating_sub(report.samples_out);
    let smoothing = config.position_tolerance > 0.0 || config.orientation_tolerance > 0.0;
    if let (Some(kept), true) = (demo.get_mut(..kept), smoothing) {
        smooth(kept, config, recorder_step, &mut report);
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
