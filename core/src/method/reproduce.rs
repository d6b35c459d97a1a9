//! Reproduction (paper III-C): the adapted program read sample by sample, with the
//! blend near the hulls, resampled at a rate, or as a stream at the control rate.

use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};

use crate::math;
use crate::method::adapt::{
    Adaptation, Adapted, BlendShape, PoseMap, SegmentMap, Window, WINDOW_RAMP,
};
use crate::method::pose::{
    interpolate, interpolate_rotated, lerp_point, slerp_short, Pose, PoseFault,
};
use crate::method::program::{Program, StoredSample, NO_FRAME};
use crate::Error;

/// One output sample: time (s), `tool2world`, gripper (m), segment index.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Setpoint {
    /// Seconds.
    pub t: f32,
    /// `tool2world`.
    pub pose: Pose,
    /// Gripper opening, metres (copied from the demonstration).
    pub gripper: f32,
    /// Segment of the program the setpoint comes from.
    pub segment: u16,
}

/// How a reproduced sample was mapped (for plots and reports).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Mapping {
    /// Rigidly with one frame.
    Object,
    /// By a transfer map alone (stretched transfer frame).
    Transfer,
    /// By two maps at once: the two-frame model's window, or a blend band.
    Blend,
}

/// A position in the program's time line for streaming: remembers the last sample
/// interval so that calls with non-decreasing `t` cost O(1) each, and the two
/// reproduced samples around it, so that the calls within one interval (nine in ten
/// for a 1 kHz loop over a 100 Hz demonstration) only interpolate them.
///
/// The held samples are used again only with the same program and adaptation (by
/// place in memory) and after no [`Adaptation::update`] of it. A program or an
/// adaptation put in the place of another (learned again into the same storage,
/// `slot = adapt(..)`) is not told apart: start a new `Cursor::default()` with it.
#[derive(Clone, Copy, Debug, Default)]
pub struct Cursor {
    index: usize,
    held: Held,
}

/// The reproduced samples `index` and `index + 1` of the adaptation `of` (none yet:
/// `None`).
#[derive(Clone, Copy, Debug, Default)]
struct Held {
    of: Option<Stamp>,
    index: usize,
    a: HeldSample,
    b: HeldSample,
}

/// Which program and adaptation samples were reproduced from: their addresses and
/// the adaptation's [`Adaptation::revision`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Stamp {
    program: usize,
    adaptation: usize,
    revision: u32,
}

/// A reproduced sample with its orientation as a unit quaternion (converted once,
/// interpolated at every call within its interval).
#[derive(Clone, Copy, Debug)]
struct HeldSample {
    setpoint: Setpoint,
    rotation: Result<UnitQuaternion<f32>, PoseFault>,
}

impl Default for HeldSample {
    fn default() -> Self {
        HeldSample::new(Setpoint {
            t: 0.0,
            pose: Pose::IDENTITY,
            gripper: 0.0,
            segment: 0,
        })
    }
}

impl HeldSample {
    fn new(setpoint: Setpoint) -> Self {
        HeldSample {
            setpoint,
            rotation: setpoint.pose.try_rotation(),
        }
    }
}

/// How far a cursor walks sample by sample before it bisects instead.
const CURSOR_WALK: usize = 8;

/// The program-bound reading of [`Adaptation`]: its report and settings come
/// through `Deref`.
impl<'p, const N: usize, const M: usize, const S: usize> Adapted<'p, N, M, S> {
    /// Number of reproduced samples (= demonstrated samples).
    pub fn len(&self) -> usize {
        self.program.samples().len()
    }

    /// Always false for an adapted program (learning refuses empty demonstrations).
    pub fn is_empty(&self) -> bool {
        self.program.samples().is_empty()
    }

    /// The program.
    pub fn program(&self) -> &'p Program<N, M, S> {
        self.program
    }

    /// The owned maps, borrowed (what [`crate::TimeScaler`] reads beside the program).
    pub fn adaptation(&self) -> &Adaptation<M, S> {
        &self.adaptation
    }

    /// The owned maps, to keep beside the program (e.g. in a controller's state).
    pub fn into_adaptation(self) -> Adaptation<M, S> {
        self.adaptation
    }

    /// See [`Adaptation::sample`].
    pub fn sample(&self, j: usize) -> Result<Setpoint, Error> {
        self.adaptation.sample(self.program, j)
    }

    /// See [`Adaptation::mapping`].
    pub fn mapping(&self, j: usize) -> Result<Mapping, Error> {
        self.adaptation.mapping(self.program, j)
    }

    /// See [`Adaptation::reproduce_into`].
    pub fn reproduce_into(&self, out: &mut [Setpoint]) -> Result<usize, Error> {
        self.adaptation.reproduce_into(self.program, out)
    }

    /// See [`Adaptation::setpoint_at`].
    pub fn setpoint_at(&self, cursor: &mut Cursor, t: f32) -> Result<Setpoint, Error> {
        self.adaptation.setpoint_at(self.program, cursor, t)
    }

    /// See [`Adaptation::resample_len`].
    pub fn resample_len(&self, rate_hz: f32) -> Result<usize, Error> {
        self.adaptation.resample_len(self.program, rate_hz)
    }

    /// See [`Adaptation::resample_into`].
    pub fn resample_into(&self, rate_hz: f32, out: &mut [Setpoint]) -> Result<usize, Error> {
        self.adaptation.resample_into(self.program, rate_hz, out)
    }
}

/// The spatial progress of `pose` from frame `from` to frame `to`,
/// `d_from / (d_from + d_to)`; `None` for a frame the program does not have.
fn spatial_progress<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
    from: u8,
    to: u8,
    pose: &Pose,
) -> Option<f32> {
    let frames = program.frames();
    let (from, to) = (frames.get(usize::from(from))?, frames.get(usize::from(to))?);
    let d_from = math::norm(&(pose.point() - from.pose.point()));
    let d_to = math::norm(&(pose.point() - to.pose.point()));
    // d_from + d_to >= |O_from - O_to| > 0 for the distinct frames of a program.
    Some(d_from / (d_from + d_to))
}

/// The spatial progress at sample `a` of a window from frame `from` to `to` and its
/// growth to sample `b`; `None` when it does not grow (by less than 1e-3: the
/// window then goes by its time weight alone).
pub(crate) fn spatial_progress_ends<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
    from: u8,
    to: u8,
    a: u32,
    b: u32,
) -> Option<(f32, f32)> {
    let samples = program.samples();
    let at = |j: u32| spatial_progress(program, from, to, &samples.get(j as usize)?.sample.pose);
    let (start, end) = (at(a)?, at(b)?);
    let span = end - start;
    (span > 1e-3).then_some((start, span))
}

impl<const M: usize, const S: usize> Adaptation<M, S> {
    /// Stored sample `j` of `program`, once the adaptation is checked to be of it.
    fn stored<'p, const N: usize>(
        &self,
        program: &'p Program<N, M, S>,
        j: usize,
    ) -> Result<&'p StoredSample, Error> {
        self.check(program)?;
        program
            .samples()
            .get(j)
            .ok_or(Error::SampleOutOfRange { index: j })
    }

    /// Reproduced sample `j`, at the demonstrated time. O(1).
    pub fn sample<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        j: usize,
    ) -> Result<Setpoint, Error> {
        let stored = self.stored(program, j)?;
        let pose = self.map_sample(program, j, stored)?;
        Ok(Setpoint {
            t: stored.sample.t,
            pose,
            gripper: stored.sample.gripper,
            segment: stored.segment,
        })
    }

    /// How sample `j` is mapped. O(1).
    pub fn mapping<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        j: usize,
    ) -> Result<Mapping, Error> {
        let stored = self.stored(program, j)?;
        let corrupt = Error::CorruptProgram {
            at: usize::from(stored.segment),
        };
        let j = u32::try_from(j).map_err(|_| corrupt)?;
        Ok(
            match self
                .segment_maps
                .get(usize::from(stored.segment))
                .ok_or(corrupt)?
            {
                SegmentMap::Frame { before, after, .. } => {
                    let inside = before.is_some_and(|w| j < w.b) || after.is_some_and(|w| j > w.a);
                    if inside {
                        Mapping::Blend
                    } else {
                        Mapping::Object
                    }
                }
                SegmentMap::TwoFrame { .. } => Mapping::Blend,
                SegmentMap::Stretch { .. } => {
                    if stored.blend_frame != NO_FRAME && self.config.blend != BlendShape::Off {
                        Mapping::Blend
                    } else {
                        Mapping::Transfer
                    }
                }
            },
        )
    }

    fn frame_map(&self, frame: u8) -> Result<&PoseMap, Error> {
        self.frame_maps
            .get(usize::from(frame))
            .ok_or(Error::CorruptProgram {
                at: usize::from(frame),
            })
    }

    /// The two-frame map inside a window. Orientations go from one map to the other
    /// with the window's time weight, which bounds the added angular speed;
    /// positions linearly with the sample's spatial progress between the two frame
    /// origins, `d_from / (d_from + d_to)` (measured in the demonstration and
    /// rescaled to run from 0 at the window's start to 1 at its end), so that where
    /// the path is near one frame it moves with that frame, and a straight path
    /// between two frames that only translate stays the straight path between their
    /// new origins (the blend of two translations is affine in the progress), except
    /// in the window's first and last quarter of time, where it is pulled to the
    /// ends' maps ([`pulled_to_the_ends`]) so that the velocity is continuous there. A
    /// window over which that progress does not grow falls back to the time weight.
    fn between<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        window: &Window,
        stored: &StoredSample,
    ) -> Result<Pose, Error> {
        let demo = &stored.sample.pose;
        let mut rotation = None;
        let a = self
            .frame_map(window.from)?
            .apply_rotated(demo, &mut rotation)?;
        let b = self
            .frame_map(window.to)?
            .apply_rotated(demo, &mut rotation)?;
        if a.bits_eq(&b) {
            return Ok(a);
        }
        let w_time = window.weight(stored.sample.t);
        let w_space = window
            .progress
            .zip(spatial_progress(program, window.from, window.to, demo))
            .map_or(w_time, |((start, span), here)| {
                pulled_to_the_ends(
                    ((here - start) / span).clamp(0.0, 1.0),
                    window.fraction(stored.sample.t),
                )
            });
        let (Ok(qa), Ok(qb)) = (a.try_rotation(), b.try_rotation()) else {
            return Err(Error::CorruptProgram {
                at: usize::from(stored.segment),
            });
        };
        Ok(Pose::from_parts(
            &lerp_point(&a.point(), &b.point(), w_space),
            &slerp_short(&qa, &qb, w_time),
        ))
    }

    fn map_sample<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        j: usize,
        stored: &StoredSample,
    ) -> Result<Pose, Error> {
        let demo = &stored.sample.pose;
        let corrupt = Error::CorruptProgram {
            at: usize::from(stored.segment),
        };
        let map = self
            .segment_maps
            .get(usize::from(stored.segment))
            .ok_or(corrupt)?;
        let transfer = match map {
            SegmentMap::Frame {
                frame,
                before,
                after,
            } => {
                let j = u32::try_from(j).map_err(|_| corrupt)?;
                return match (before, after) {
                    (Some(w), _) if j < w.b => self.between(program, w, stored),
                    (_, Some(w)) if j > w.a => self.between(program, w, stored),
                    _ => self.frame_map(*frame)?.apply(demo),
                };
            }
            SegmentMap::Stretch { map, .. } => map.apply(demo)?,
            SegmentMap::TwoFrame { window, .. } => self.between(program, window, stored)?,
        };
        if stored.blend_frame == NO_FRAME || self.config.blend == BlendShape::Off {
            return Ok(transfer);
        }
        let rigid = self.frame_map(stored.blend_frame)?.apply(demo)?;
        // `interpolate` returns `rigid` itself when both agree, which keeps an
        // unchanged scene exact.
        Ok(interpolate(
            &rigid,
            &transfer,
            self.config.blend.weight(stored.blend_d_norm),
        ))
    }

    /// Writes every reproduced sample into `out` (one per demonstrated sample) and
    /// returns how many. O(n).
    pub fn reproduce_into<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        out: &mut [Setpoint],
    ) -> Result<usize, Error> {
        let n = program.samples().len();
        if out.len() < n {
            return Err(Error::OutputTooSmall { needed: n });
        }
        for (j, slot) in out.iter_mut().enumerate().take(n) {
            *slot = self.sample(program, j)?;
        }
        Ok(n)
    }

    /// The setpoint at time `t` (seconds, the demonstration's clock), interpolated
    /// between the two reproduced samples around it: positions linearly, orientations
    /// by slerp, the gripper linearly. Before the first sample it is the first, after
    /// the last the last. O(1) for non-decreasing `t` that advances at most a few
    /// samples per call (a control loop at or above the demonstration's rate),
    /// O(log n) otherwise. The two samples are reproduced when `t` enters their
    /// interval (one of them when it enters the next) and held by `cursor` for the
    /// calls within it.
    pub fn setpoint_at<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        cursor: &mut Cursor,
        t: f32,
    ) -> Result<Setpoint, Error> {
        let samples = program.samples();
        let last = samples
            .len()
            .checked_sub(1)
            .ok_or(Error::CorruptProgram { at: 0 })?;
        let time = |j: usize| samples.get(j).map_or(f32::INFINITY, |s| s.sample.t);
        if !(t > time(0)) {
            cursor.index = 0;
            return self.sample(program, 0);
        }
        if t >= time(last) {
            cursor.index = last;
            return self.sample(program, last);
        }
        // Invariant wanted: time(index) <= t < time(index + 1).
        let mut index = cursor.index.min(last);
        if time(index) > t {
            index = 0;
        }
        let mut steps = 0;
        while time(index.saturating_add(1)) <= t && steps < CURSOR_WALK {
            index = index.saturating_add(1);
            steps += 1;
        }
        if time(index.saturating_add(1)) <= t {
            // Bisect in (index, last]: time(lo) <= t < time(hi).
            let (mut lo, mut hi) = (index, last);
            while hi.saturating_sub(lo) > 1 {
                let mid = lo + (hi - lo) / 2;
                if time(mid) <= t {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            index = lo;
        }
        cursor.index = index;
        let held = self.held(program, cursor, index)?;
        let (a, b) = (&held.a.setpoint, &held.b.setpoint);
        let alpha = (t - a.t) / (b.t - a.t);
        if !(alpha > 0.0) {
            return Ok(*a);
        }
        Ok(Setpoint {
            t,
            pose: interpolate_rotated(&a.pose, &b.pose, alpha, || {
                (held.a.rotation, held.b.rotation)
            }),
            gripper: a.gripper + (b.gripper - a.gripper) * alpha,
            segment: a.segment,
        })
    }

    /// The reproduced samples `index` and `index + 1`, from `cursor` where it holds
    /// them (or the first of them, after a step to the next interval), and held there.
    fn held<'c, const N: usize>(
        &self,
        program: &Program<N, M, S>,
        cursor: &'c mut Cursor,
        index: usize,
    ) -> Result<&'c Held, Error> {
        self.check(program)?;
        let of = Stamp {
            program: core::ptr::from_ref(program).addr(),
            adaptation: core::ptr::from_ref(self).addr(),
            revision: self.revision,
        };
        let next = index.saturating_add(1);
        let held = &mut cursor.held;
        if held.of != Some(of) || held.index != index {
            // After a step to the next interval only its end is new.
            let step = held.of == Some(of) && held.index.saturating_add(1) == index;
            let first = if step { next } else { index };
            // Unusable until both samples are in.
            held.of = None;
            for j in first..=next {
                held.a = held.b;
                held.b = HeldSample::new(self.sample(program, j)?);
            }
            held.index = index;
            held.of = Some(of);
        }
        Ok(held)
    }

    /// Number of setpoints [`Adapted::resample_into`] writes at `rate_hz`: the grid
    /// `t_0 + k / rate` up to the last sample, plus the last sample itself when it
    /// is not on the grid.
    pub fn resample_len<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        rate_hz: f32,
    ) -> Result<usize, Error> {
        resample_grid(program.duration(), rate_hz).map(|(ticks, extra)| ticks + extra)
    }

    /// Resamples the reproduction at `rate_hz` into `out`; returns the count. The
    /// same code as the stream ([`Adapted::setpoint_at`]) at [`grid_time`]s, so both
    /// agree exactly; the final setpoint is at the last sample's own time.
    pub fn resample_into<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        rate_hz: f32,
        out: &mut [Setpoint],
    ) -> Result<usize, Error> {
        let needed = self.resample_len(program, rate_hz)?;
        if out.len() < needed {
            return Err(Error::OutputTooSmall { needed });
        }
        let samples = program.samples();
        let t0 = samples.first().map_or(0.0, |s| s.sample.t);
        let t_end = samples.last().map_or(t0, |s| s.sample.t);
        let mut cursor = Cursor::default();
        for (k, slot) in out.iter_mut().enumerate().take(needed) {
            // The final setpoint is the last sample itself: `t0 + duration` need not
            // round back to its time (it fell one ulp short in ~8% of random demos).
            let t = if k.saturating_add(1) == needed {
                t_end
            } else {
                grid_time(t0, program.duration(), rate_hz, k)
            };
            *slot = self.setpoint_at(program, &mut cursor, t)?;
        }
        Ok(needed)
    }
}

/// The position weight for spatial progress `progress` at time fraction `s` of a
/// window: `progress` itself, pulled toward 0 in the first [`WINDOW_RAMP`] of the
/// window's time and toward 1 in the last, each by a smoothstep, so that the weight's
/// rate is 0 at both ends (the velocity continuous where the window meets a frame's
/// rigid map) and the straight-line progress holds in between.
fn pulled_to_the_ends(progress: f32, s: f32) -> f32 {
    let smooth = |x: f32| {
        let x = x.clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    };
    let to_start = 1.0 - smooth(s / WINDOW_RAMP);
    let to_end = smooth((s - (1.0 - WINDOW_RAMP)) / WINDOW_RAMP);
    progress * (1.0 - to_start) + to_end * (1.0 - progress)
}

/// `(ticks on the grid, 1 if the end is off the grid else 0)`.
fn resample_grid(duration: f32, rate_hz: f32) -> Result<(usize, usize), Error> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(Error::BadRate);
    }
    let span = duration * rate_hz;
    if !(span.is_finite() && span < 1e8) {
        return Err(Error::BadRate);
    }
    let whole = libm::floorf(span);
    // An end within a thousandth of a tick of the grid counts as on it.
    let extra = usize::from(span - whole > 1e-3);
    Ok((whole as usize + 1, extra))
}

/// Time of grid point `k` (`t0 + duration` past the grid; [`Adapted::resample_into`]
/// ends on the last sample's own time instead, which that sum may miss by an ulp).
pub fn grid_time(t0: f32, duration: f32, rate_hz: f32, k: usize) -> f32 {
    (t0 + k as f32 / rate_hz).min(t0 + duration)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The position weight: 0 at the window's start and (to rounding) 1 at its end
    /// whatever the progress, the progress itself between the time ramps, monotone
    /// in both the progress and the time.
    #[test]
    fn position_weight_is_the_progress_between_its_time_ramps() {
        let grid = |k: u32| k as f32 / 100.0;
        for i in 0..=100 {
            let progress = grid(i);
            assert_eq!(pulled_to_the_ends(progress, 0.0), 0.0);
            assert!((pulled_to_the_ends(progress, 1.0) - 1.0).abs() <= 1e-6);
            let mut last = 0.0;
            for k in 0..=100 {
                let s = grid(k);
                let w = pulled_to_the_ends(progress, s);
                if (WINDOW_RAMP..=1.0 - WINDOW_RAMP).contains(&s) {
                    assert_eq!(w, progress, "progress {progress} at {s}");
                }
                assert!(w >= last - 1e-6, "not monotone in time at {s}");
                if i > 0 {
                    assert!(w >= pulled_to_the_ends(grid(i - 1), s) - 1e-6);
                }
                last = w;
            }
        }
    }

    #[test]
    fn grid_counts_the_end() {
        assert_eq!(resample_grid(1.0, 10.0), Ok((11, 0)));
        assert_eq!(resample_grid(1.05, 10.0), Ok((11, 1)));
        assert_eq!(resample_grid(1.0, 0.0), Err(Error::BadRate));
        assert_eq!(resample_grid(1.0, f32::NAN), Err(Error::BadRate));
    }
}
