//! Adaptation (paper III-C): maps of the program's frames into a new scene and, per
//! segment, the rigid object map, the stretched transfer map or the two-frame map
//! (its window chosen here); [`crate::method::reproduce`] reads samples through them.

use heapless::Vec;
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::math;
use crate::method::pose::{Pose, PoseFault};
use crate::method::program::{Frame, Program, SceneObject, Segment, SegmentKind, StoredSample};
use crate::method::reproduce::spatial_progress_ends;
use crate::method::transfer::{transfer_frame, TransferFrame, MIN_STRETCH_LENGTH};
use crate::Error;

/// How transfer samples are mapped into the new scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TransferModel {
    /// The paper's: rigid with the transfer frame `V`, stretched along its x axis.
    Stretch,
    /// Beyond the paper: each transfer sample is mapped rigidly by both neighbouring
    /// frames and the two results are interpolated with a minimum-jerk weight of the
    /// sample's time fraction through the transfer, so the result is continuous in
    /// position, velocity and acceleration at both ends.
    TwoFrame,
}

/// The blend between a transfer result and the nearest frame's rigid result for
/// transfer samples in that frame's band `d_max < dist < d_blend`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BlendShape {
    /// No blending.
    Off,
    /// The paper's `b = 1 / (1 + exp(-16 (d_norm - 0.5)))` (3.4e-4 at `d_norm = 0`).
    PaperSigmoid,
    /// The same sigmoid rescaled to be exactly 0 at `d_norm = 0` and 1 at `d_norm = 1`.
    NormalisedSigmoid,
}

impl BlendShape {
    /// Weight of the transfer result at `d_norm` (the frame's rigid result gets `1 - b`).
    pub fn weight(self, d_norm: f32) -> f32 {
        let sigmoid = |d: f32| 1.0 / (1.0 + libm::expf(-16.0 * (d - 0.5)));
        match self {
            BlendShape::Off => 1.0,
            BlendShape::PaperSigmoid => sigmoid(d_norm),
            BlendShape::NormalisedSigmoid => {
                let (lo, hi) = (sigmoid(0.0), sigmoid(1.0));
                ((sigmoid(d_norm) - lo) / (hi - lo)).clamp(0.0, 1.0)
            }
        }
    }
}

/// Over which stretch of time the two-frame model moves from the preceding frame's
/// map to the following frame's map.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TransferWindow {
    /// The transfer segment only.
    Tight,
    /// As wide as needed for the correction (the difference between the two maps)
    /// to add at most `(speed_ratio - 1)` times the demonstration's peak linear and
    /// angular speed, within the segment's reach ([`crate::Segment::reach_first`]).
    SpeedBounded {
        /// Target ratio of adapted to demonstrated peak speed, `> 1`.
        speed_ratio: f32,
    },
    /// Always the whole reach.
    Widest,
}

/// How the start frame `f_0` (the robot's tool pose when the motion starts) maps the
/// samples it holds into the new scene: the head of every task, and the whole of a
/// task done in free space (no object within `d_max`), which is one `f_0` segment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum StartMapping {
    /// The paper's: rigidly with the start pose, orientation included, so a tool
    /// that starts turned about its own axis turns the task by as much.
    Rigid,
    /// Positions move with the start position and turn about `up` with the next
    /// frame the demonstration goes to: by the mean, weighted `heading_share` to
    /// `1 - heading_share`, of the change of heading (angle about `up`) of the line
    /// from the start to that frame and of that frame's own turn about `up` (the
    /// twist of its orientation change), taken as directions `(cos, sin)`. With no
    /// such frame (a task in free space) they only translate. Orientations carry the
    /// start orientation's change as [`StartMapping::Rigid`] does,
    /// `q_j' = q_0' q_0^-1 q_j`. The tool's grip at the start never moves the path; a
    /// turn of the whole scene about `up` turns it.
    TurnWithNext {
        /// Weight of the heading change against the next frame's turn, 0 to 1.
        heading_share: f32,
    },
}

/// Reproduction settings. [`AdaptConfig::default`] is the measured default (see the
/// README); [`AdaptConfig::PAPER`] is the paper exactly.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AdaptConfig {
    /// Transfer model.
    pub transfer: TransferModel,
    /// Blend near the hulls.
    pub blend: BlendShape,
    /// Window of the two-frame model (ignored by [`TransferModel::Stretch`]).
    pub window: TransferWindow,
    /// Map of the start frame `f_0`.
    pub start: StartMapping,
}

impl AdaptConfig {
    /// The paper's method as published: stretched transfers, its sigmoid.
    pub const PAPER: AdaptConfig = AdaptConfig {
        transfer: TransferModel::Stretch,
        blend: BlendShape::PaperSigmoid,
        window: TransferWindow::Tight,
        start: StartMapping::Rigid,
    };
}

impl Default for AdaptConfig {
    fn default() -> Self {
        AdaptConfig {
            transfer: TransferModel::TwoFrame,
            blend: BlendShape::Off,
            window: TransferWindow::Widest,
            start: StartMapping::TurnWithNext { heading_share: 0.0 },
        }
    }
}

/// What an adaptation did, beside its result.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AdaptReport {
    /// Frames whose pose differs from the demonstration (bit-wise).
    pub moved_frames: u16,
    /// Stretched transfers whose hulls overlap in the new scene (`L' <= 0`): their
    /// x extent is squashed to 0 at the cut point of the preceding frame.
    pub squashed_transfers: u16,
    /// Two-frame transfers whose [`TransferWindow::SpeedBounded`] window could not
    /// be made as wide as the speed bound asks (the reach ran out).
    pub limited_windows: u16,
}

/// A map of demonstrated poses into the new scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum PoseMap {
    /// The frame did not move: the demonstrated bits are returned as they are.
    Identity,
    /// `F_new * F_demo^-1`.
    Rigid(Isometry3<f32>),
    /// `positions` on positions, `rotation * q` on orientations.
    Start {
        positions: Isometry3<f32>,
        rotation: UnitQuaternion<f32>,
    },
    /// `V' * diag(k, 1, 1) * V^-1` on positions, `V' * V^-1` on orientations.
    Stretch {
        demo2local: Isometry3<f32>,
        scale: f32,
        local2new: Isometry3<f32>,
    },
}

impl PoseMap {
    pub(crate) fn apply(&self, pose: &Pose) -> Result<Pose, Error> {
        self.apply_rotated(pose, &mut None)
    }

    /// [`PoseMap::apply`] with `pose`'s orientation ([`Pose::try_rotation`]) kept in
    /// `rotation`: converted by the first map that turns it, reused by the next (two
    /// maps applied to one pose).
    pub(crate) fn apply_rotated(
        &self,
        pose: &Pose,
        rotation: &mut Option<Result<UnitQuaternion<f32>, PoseFault>>,
    ) -> Result<Pose, Error> {
        let mut rotation = || {
            rotation
                .get_or_insert_with(|| pose.try_rotation())
                .map_err(|_| Error::CorruptProgram { at: 0 })
        };
        match self {
            PoseMap::Identity => Ok(*pose),
            PoseMap::Rigid(map) => Ok(Pose::from_parts(
                &(map * pose.point()),
                &(map.rotation * rotation()?),
            )),
            PoseMap::Start {
                positions,
                rotation: turn,
            } => Ok(Pose::from_parts(
                &(positions * pose.point()),
                &(turn * rotation()?),
            )),
            PoseMap::Stretch {
                demo2local,
                scale,
                local2new,
            } => {
                let mut local = demo2local * pose.point();
                local.x *= *scale;
                Ok(Pose::from_parts(
                    &(local2new * local),
                    &(local2new.rotation * demo2local.rotation * rotation()?),
                ))
            }
        }
    }
}

/// Where the two-frame model goes from frame `from`'s map (weight 0, at and before
/// sample `a`) to frame `to`'s (weight 1, at and after sample `b`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Window {
    pub(crate) from: u8,
    pub(crate) to: u8,
    pub(crate) a: u32,
    pub(crate) b: u32,
    pub(crate) t_a: f32,
    pub(crate) t_b: f32,
    /// The demonstration's spatial progress at `a` and its growth to `b`
    /// ([`spatial_progress_ends`]), computed once here instead of at every sample.
    pub(crate) progress: Option<(f32, f32)>,
}

impl Window {
    pub(crate) fn weight(&self, t: f32) -> f32 {
        window_weight(self.fraction(t))
    }

    /// Where time `t` lies in the window, 0 at its start, 1 at its end.
    pub(crate) fn fraction(&self, t: f32) -> f32 {
        (t - self.t_a) / (self.t_b - self.t_a)
    }
}

/// How one segment is reproduced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum SegmentMap {
    /// With frame `frame`'s map, except where a neighbouring transfer's window
    /// reaches in.
    Frame {
        frame: u8,
        before: Option<Window>,
        after: Option<Window>,
    },
    /// With a stretched transfer map; `squashed` when the new hulls overlap.
    Stretch { map: PoseMap, squashed: bool },
    /// Between the maps of the two frames; `limited` when the speed bound asked for a
    /// wider window than the reach allows.
    TwoFrame { window: Window, limited: bool },
}

/// The maps of a program into a new scene, per frame and per segment: the owned part
/// of an adaptation, for a controller that keeps it beside its program (every method
/// takes the program it was made for; another program is refused with
/// [`Error::CorruptProgram`]).
#[derive(Clone, Debug)]
pub struct Adaptation<const M: usize, const S: usize> {
    pub(crate) frame_maps: Vec<PoseMap, M>,
    pub(crate) segment_maps: Vec<SegmentMap, S>,
    pub(crate) config: AdaptConfig,
    report: AdaptReport,
    /// Each frame's pose in the scene adapted to (what `update` compares with).
    pub(crate) new_poses: Vec<Pose, M>,
    /// Sample count of the program it was made for ([`UNUSABLE`] after a failed update).
    pub(crate) samples: usize,
    /// Counts the (re-)adaptations of this storage: what a [`crate::Cursor`]'s held
    /// samples are checked against.
    pub(crate) revision: u32,
}

/// A program adapted to a new scene, made by [`adapt`]: the program and its
/// [`Adaptation`]; every sample is O(1).
#[derive(Clone, Debug)]
pub struct Adapted<'p, const N: usize, const M: usize, const S: usize> {
    pub(crate) program: &'p Program<N, M, S>,
    pub(crate) adaptation: Adaptation<M, S>,
}

/// Adapts `program` to a new scene: `start` is the robot's current tool pose
/// (`f_0`), `objects` the objects found. Frames are matched by kind and name: an
/// object with the frame's name and kind first, else the first unused object of that
/// kind. Objects of a kind the program does not use are refused
/// ([`Error::UnknownObjectKind`]); extra objects of a known kind are ignored.
pub fn adapt<'p, const N: usize, const M: usize, const S: usize>(
    program: &'p Program<N, M, S>,
    start: &Pose,
    objects: &[SceneObject],
    config: &AdaptConfig,
) -> Result<Adapted<'p, N, M, S>, Error> {
    let mut adaptation = Adaptation::new(*config);
    adaptation.compute(program, start, objects, None)?;
    Ok(Adapted {
        program,
        adaptation,
    })
}

impl<const N: usize, const M: usize, const S: usize> Adapted<'_, N, M, S> {
    /// Re-adapts in place to a changed scene: [`Adaptation::update`] with this
    /// program. Nothing of the adaptation is copied (a fresh [`adapt`] returns its
    /// result by value, a copy of all its slots on targets where the compiler does
    /// not build it in place).
    pub fn update(
        &mut self,
        start: &Pose,
        objects: &[SceneObject],
        from_segment: usize,
    ) -> Result<AdaptReport, Error> {
        self.adaptation
            .update(self.program, start, objects, from_segment)
    }
}

/// An adapted program reads as its adaptation ([`Adaptation::report`],
/// [`Adaptation::config`]); its own methods bind the program.
impl<const N: usize, const M: usize, const S: usize> core::ops::Deref for Adapted<'_, N, M, S> {
    type Target = Adaptation<M, S>;
    fn deref(&self) -> &Adaptation<M, S> {
        &self.adaptation
    }
}

/// `Adaptation::samples` of an adaptation that must not be used (no program has this
/// many samples).
const UNUSABLE: usize = usize::MAX;

impl<const M: usize, const S: usize> Adaptation<M, S> {
    /// Storage for an adaptation with `config`, mapping nothing yet: unusable (every
    /// call returns [`Error::CorruptProgram`]) until [`Adaptation::update`] adapts it
    /// in place, a fresh adaptation then.
    pub const fn new(config: AdaptConfig) -> Self {
        Adaptation {
            frame_maps: Vec::new(),
            segment_maps: Vec::new(),
            new_poses: Vec::new(),
            config,
            report: AdaptReport {
                moved_frames: 0,
                squashed_transfers: 0,
                limited_windows: 0,
            },
            samples: UNUSABLE,
            revision: 0,
        }
    }

    /// What the adaptation did.
    pub fn report(&self) -> AdaptReport {
        self.report
    }

    /// The settings used.
    pub fn config(&self) -> AdaptConfig {
        self.config
    }

    /// Refuses a program other than the one this adaptation was made for (by shape).
    pub(crate) fn check<const N: usize>(&self, program: &Program<N, M, S>) -> Result<(), Error> {
        let same = program.samples().len() == self.samples
            && program.segments().len() == self.segment_maps.len()
            && program.frames().len() == self.frame_maps.len();
        if same {
            Ok(())
        } else {
            Err(Error::CorruptProgram { at: 0 })
        }
    }

    /// Re-adapts to a changed scene (the robot's `start` and the `objects`), reusing
    /// what did not change: a frame whose new pose has the same bits as in the last
    /// adaptation keeps its map, segments before `from_segment` (already executed)
    /// are not rebuilt (what they give afterwards is unspecified), and the others are
    /// rebuilt only when a frame they depend on moved. Every sample of segment
    /// `from_segment` on is then the same, bit for bit, as after a fresh [`adapt`] to
    /// this scene; `from_segment = 0` gives a fresh adaptation. On error the
    /// adaptation is unusable (every call returns [`Error::CorruptProgram`]) until an
    /// update succeeds.
    pub fn update<const N: usize>(
        &mut self,
        program: &Program<N, M, S>,
        start: &Pose,
        objects: &[SceneObject],
        from_segment: usize,
    ) -> Result<AdaptReport, Error> {
        // After a failed update nothing is reused: the maps may be half rebuilt.
        let reuse_from = if self.samples == UNUSABLE {
            None
        } else {
            self.check(program)?;
            Some(from_segment)
        };
        let result = self.compute(program, start, objects, reuse_from);
        if result.is_err() {
            self.samples = UNUSABLE;
        }
        result.map(|()| self.report)
    }

    /// Builds the maps for a scene; `reuse_from = Some(k)` keeps what did not change
    /// and every map of the segments before `k`. Three passes: the frame maps, the
    /// two-frame transfer windows, the segment maps.
    fn compute<const N: usize>(
        &mut self,
        program: &Program<N, M, S>,
        start: &Pose,
        objects: &[SceneObject],
        reuse_from: Option<usize>,
    ) -> Result<(), Error> {
        self.revision = self.revision.wrapping_add(1);
        // Locals filled in place (a returned `Vec` is a copy of its whole capacity).
        let mut new_frames: Vec<Option<NewFrame<'_>>, M> = Vec::new();
        check_scene(program, start, objects, &mut new_frames)?;
        let reuse = reuse_from.is_some()
            && self.frame_maps.len() == program.frames().len()
            && self.segment_maps.len() == program.segments().len();
        let from_segment = if reuse { reuse_from.unwrap_or(0) } else { 0 };
        if !reuse {
            self.frame_maps.clear();
            self.segment_maps.clear();
            self.new_poses.clear();
        }
        let rebuild = Rebuild {
            reuse,
            from_segment,
        };
        let (changed, moved_frames) = self.map_frames(program, &new_frames, reuse)?;
        let mut windows: Vec<Option<(Window, bool)>, S> = Vec::new();
        self.choose_windows(program, &changed, rebuild, &mut windows)?;
        self.map_segments(program, &windows, &changed, rebuild)?;
        let count = |f: &dyn Fn(&SegmentMap) -> bool| {
            let n = self.segment_maps.iter().filter(|m| f(m)).count();
            u16::try_from(n).unwrap_or(u16::MAX)
        };
        self.report = AdaptReport {
            moved_frames,
            squashed_transfers: count(&|m| matches!(m, SegmentMap::Stretch { squashed: true, .. })),
            limited_windows: count(&|m| matches!(m, SegmentMap::TwoFrame { limited: true, .. })),
        };
        self.samples = program.samples().len();
        Ok(())
    }

    /// Pass 1, the frame maps from the frames' new poses (`f_0`'s map turns toward
    /// the next frame the demonstration goes to, so it is rebuilt when that frame
    /// moved). Returns which frames changed since the last adaptation and how many
    /// moved from the demonstration.
    fn map_frames<const N: usize>(
        &mut self,
        program: &Program<N, M, S>,
        new_frames: &[Option<NewFrame<'_>>],
        reuse: bool,
    ) -> Result<(Vec<bool, M>, u16), Error> {
        let new_pose_of = |i: usize| {
            new_frames
                .get(i)
                .copied()
                .flatten()
                .ok_or(Error::MissingObject { frame: i })
        };
        let up = Vector3::from(program.up());
        let frames = program.frames();
        // The next frame the demonstration goes to after its head and its new pose.
        let next = match next_frame(program) {
            Some(k) => Some((k, new_pose_of(k)?)),
            None => None,
        };
        let full = Error::TooManyFrames { capacity: M };
        let mut changed: Vec<bool, M> = Vec::new();
        let mut moved_frames: u16 = 0;
        for (i, frame) in frames.iter().enumerate() {
            let new = new_pose_of(i)?;
            let new_pose = *new.pose;
            let unmoved = new_pose.bits_eq(&frame.pose);
            if !unmoved {
                moved_frames = moved_frames.saturating_add(1);
            }
            let same = |i: usize, new: &Pose| self.new_poses.get(i).is_some_and(|p| p.bits_eq(new));
            let same_as_last = reuse
                && same(i, &new_pose)
                && (i != 0 || next.is_none_or(|(k, next)| same(k, next.pose)));
            changed.push(!same_as_last).map_err(|_| full)?;
            if same_as_last {
                continue;
            }
            let map = if i == 0 {
                let next_poses = next
                    .as_ref()
                    .and_then(|(k, next)| Some((&frames.get(*k)?.pose, next)));
                start_map(self.config.start, &frame.pose, &new, &up, next_poses)
                    .ok_or(Error::CorruptProgram { at: 0 })?
            } else if unmoved {
                PoseMap::Identity
            } else {
                let demo = frame
                    .pose
                    .try_isometry()
                    .map_err(|_| Error::CorruptProgram { at: i })?;
                PoseMap::Rigid(new.isometry * demo.inverse())
            };
            match (self.frame_maps.get_mut(i), self.new_poses.get_mut(i)) {
                (Some(slot), Some(pose)) => {
                    *slot = map;
                    *pose = new_pose;
                }
                _ => {
                    self.frame_maps.push(map).map_err(|_| full)?;
                    self.new_poses.push(new_pose).map_err(|_| full)?;
                }
            }
        }
        Ok((changed, moved_frames))
    }

    /// Pass 2, the transfer windows of the two-frame model, per segment (kept where
    /// nothing they depend on changed), pushed onto the empty `windows`.
    fn choose_windows<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        changed: &[bool],
        rebuild: Rebuild,
        windows: &mut Vec<Option<(Window, bool)>, S>,
    ) -> Result<(), Error> {
        let full = Error::TooManySegments { capacity: S };
        for (k, seg) in program.segments().iter().enumerate() {
            let old = match self.segment_maps.get(k) {
                Some(SegmentMap::TwoFrame { window, limited }) => Some((*window, *limited)),
                _ => None,
            };
            let window = match (seg.kind, self.config.transfer) {
                (SegmentKind::Transfer { from, to }, TransferModel::TwoFrame) => {
                    // A window reaches into the neighbouring segments: the one right
                    // before `from_segment` is rebuilt too.
                    let executed = k.saturating_add(1) < rebuild.from_segment;
                    let keep = rebuild.reuse
                        && (executed || !(moved(changed, from) || moved(changed, to)));
                    match (keep, old) {
                        (true, Some(old)) => Some(old),
                        _ => {
                            let maps = (
                                self.frame_maps.get(usize::from(from)),
                                self.frame_maps.get(usize::from(to)),
                            );
                            let (Some(map_from), Some(map_to)) = maps else {
                                return Err(Error::CorruptProgram { at: k });
                            };
                            let transfer = TransferMaps {
                                seg,
                                from,
                                to,
                                map_from,
                                map_to,
                            };
                            let window = choose_window(program, &transfer, &self.config.window)
                                .ok_or(Error::CorruptProgram { at: k })?;
                            Some(window)
                        }
                    }
                }
                _ => None,
            };
            windows.push(window).map_err(|_| full)?;
        }
        Ok(())
    }

    /// Pass 3, the segment maps from the frame maps and the windows.
    fn map_segments<const N: usize>(
        &mut self,
        program: &Program<N, M, S>,
        windows: &[Option<(Window, bool)>],
        changed: &[bool],
        rebuild: Rebuild,
    ) -> Result<(), Error> {
        let up = Vector3::from(program.up());
        let full = Error::TooManySegments { capacity: S };
        let reuse = rebuild.reuse;
        for (k, seg) in program.segments().iter().enumerate() {
            if reuse && k < rebuild.from_segment {
                continue;
            }
            let bad = Error::CorruptProgram { at: k };
            let map = match (seg.kind, self.config.transfer) {
                (SegmentKind::Object { frame }, _) => {
                    if usize::from(frame) >= self.frame_maps.len() {
                        return Err(bad);
                    }
                    let window = |i: Option<usize>| {
                        i.and_then(|i| windows.get(i).copied().flatten())
                            .map(|(w, _)| w)
                    };
                    SegmentMap::Frame {
                        frame,
                        before: window(k.checked_sub(1)).filter(|w| w.b > seg.first),
                        after: window(k.checked_add(1)).filter(|w| w.a < seg.last),
                    }
                }
                (SegmentKind::Transfer { .. }, TransferModel::TwoFrame) => {
                    let (window, limited) = windows.get(k).copied().flatten().ok_or(bad)?;
                    SegmentMap::TwoFrame { window, limited }
                }
                (SegmentKind::Transfer { from, to }, TransferModel::Stretch) => {
                    let kept = match self.segment_maps.get(k) {
                        Some(old @ SegmentMap::Stretch { .. })
                            if reuse && !(moved(changed, from) || moved(changed, to)) =>
                        {
                            Some(*old)
                        }
                        _ => None,
                    };
                    match kept {
                        Some(old) => old,
                        None => self.stretch_map(program, from, to, &up, k)?,
                    }
                }
            };
            match self.segment_maps.get_mut(k) {
                Some(slot) => *slot = map,
                None => self.segment_maps.push(map).map_err(|_| full)?,
            }
        }
        Ok(())
    }

    /// The stretched transfer map of segment `k` from frame `from` to frame `to`.
    fn stretch_map<const N: usize>(
        &self,
        program: &Program<N, M, S>,
        from: u8,
        to: u8,
        up: &Vector3<f32>,
        k: usize,
    ) -> Result<SegmentMap, Error> {
        let bad = Error::CorruptProgram { at: k };
        let unmoved =
            |f: u8| matches!(self.frame_maps.get(usize::from(f)), Some(PoseMap::Identity));
        if unmoved(from) && unmoved(to) {
            return Ok(SegmentMap::Stretch {
                map: PoseMap::Identity,
                squashed: false,
            });
        }
        let (f_from, f_to) = (usize::from(from), usize::from(to));
        let frames = program.frames();
        let demo_p = frames.get(f_from).ok_or(bad)?;
        let demo_s = frames.get(f_to).ok_or(bad)?;
        let coincident = Error::CoincidentFrames { a: f_from, b: f_to };
        let demo = frame_between(&demo_p.pose, &demo_s.pose, demo_p.d_max, demo_s.d_max, up)
            .ok_or(coincident)?;
        let new_p = self.new_poses.get(f_from).ok_or(bad)?;
        let new_s = self.new_poses.get(f_to).ok_or(bad)?;
        let new = frame_between(new_p, new_s, demo_p.d_max, demo_s.d_max, up).ok_or(coincident)?;
        let scale = if demo.length < MIN_STRETCH_LENGTH {
            1.0
        } else {
            new.length.max(0.0) / demo.length
        };
        Ok(SegmentMap::Stretch {
            map: PoseMap::Stretch {
                demo2local: isometry(&demo).inverse(),
                scale,
                local2new: isometry(&new),
            },
            squashed: new.length <= 0.0,
        })
    }
}

/// The next frame the demonstration goes to after its head (`f_0`'s segment): the
/// first object segment's frame other than `f_0`, or the first transfer's target;
/// `None` for a task in free space.
fn next_frame<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
) -> Option<usize> {
    program.segments().iter().find_map(|s| match s.kind {
        SegmentKind::Object { frame } if frame != 0 => Some(usize::from(frame)),
        SegmentKind::Transfer { to, .. } => Some(usize::from(to)),
        SegmentKind::Object { .. } => None,
    })
}

/// The start frame's map from its demonstrated pose `demo` to `new`, with `next` the
/// demonstrated and new pose of the next frame the demonstration goes to. `None`
/// for a non-unit orientation or a zero `up`.
fn start_map(
    mapping: StartMapping,
    demo: &Pose,
    new: &NewFrame<'_>,
    up: &Vector3<f32>,
    next: Option<(&Pose, &NewFrame<'_>)>,
) -> Option<PoseMap> {
    let next_unmoved =
        next.is_none_or(|(a, b)| a.bits_eq(b.pose)) || mapping == StartMapping::Rigid;
    if new.pose.bits_eq(demo) && next_unmoved {
        return Some(PoseMap::Identity);
    }
    let (d, n) = (demo.try_isometry().ok()?, new.isometry);
    let StartMapping::TurnWithNext { heading_share } = mapping else {
        return Some(PoseMap::Rigid(n * d.inverse()));
    };
    let up = Unit::try_new(*up, 0.0)?;
    let turn = match next {
        None => UnitQuaternion::identity(),
        Some((o_demo, o_new)) => {
            // Both turns as vectors (cos, sin) about `up`, mixed as vectors so that a
            // turn of the whole scene turns the mix by as much. The heading change, a
            // unit vector (none for a frame straight above or below the start):
            let flat = |v: Vector3<f32>| v - up.into_inner() * up.dot(&v);
            let (a, b) = (
                flat(o_demo.point() - demo.point()),
                flat(o_new.pose.point() - new.pose.point()),
            );
            let (cos, sin) = (a.dot(&b), a.cross(&b).dot(&up));
            let norm = math::sqrt(cos * cos + sin * sin);
            let heading = if norm > 0.0 {
                (cos / norm, sin / norm)
            } else {
                (0.0, 0.0)
            };
            // The frame's twist about `up`, `(w^2 - u^2, 2 w u)` for its turn with
            // scalar part `w` and `u` along `up`: of length 1 for a turn about `up`,
            // shrinking to 0 toward a half turn about a horizontal axis (no twist).
            let turn = o_new.isometry.rotation * o_demo.try_rotation().ok()?.inverse();
            let (w, u) = (turn.w, turn.imag().dot(&up));
            let twist = (w * w - u * u, 2.0 * w * u);
            let s = heading_share;
            math::turn_toward(
                &up,
                s * heading.0 + (1.0 - s) * twist.0,
                s * heading.1 + (1.0 - s) * twist.1,
            )
        }
    };
    Some(PoseMap::Start {
        positions: Isometry3::from_parts(
            Translation3::from(new.pose.point() - turn * demo.point()),
            turn,
        ),
        rotation: n.rotation * d.rotation.inverse(),
    })
}

/// What an update may keep: with `reuse`, maps that did not change and every map of
/// the segments before `from_segment`.
#[derive(Clone, Copy, Debug)]
struct Rebuild {
    reuse: bool,
    from_segment: usize,
}

/// Whether frame `f` changed since the last adaptation (unknown frames did).
fn moved(changed: &[bool], f: u8) -> bool {
    changed.get(usize::from(f)).copied().unwrap_or(true)
}

/// A frame's pose in the new scene, checked, and as a rigid transform.
#[derive(Clone, Copy, Debug)]
struct NewFrame<'a> {
    pose: &'a Pose,
    isometry: Isometry3<f32>,
}

/// Pushes each frame's pose in the new scene onto the empty `new_frames`: `start`
/// for `f_0`, the matched object's for the others (`None` for a frame without one).
/// Refuses a program without frames or samples, a bad start or object pose and an
/// object of a kind the program does not use. Every pose is converted once, here.
fn check_scene<'a, const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
    start: &'a Pose,
    objects: &'a [SceneObject],
    new_frames: &mut Vec<Option<NewFrame<'a>>, M>,
) -> Result<(), Error> {
    let frames = program.frames();
    if frames.is_empty() || program.samples().is_empty() {
        return Err(Error::CorruptProgram { at: 0 });
    }
    let isometry = start
        .try_isometry()
        .map_err(|fault| Error::BadStartPose { fault })?;
    let matched = match_objects(program, objects)?;
    for _ in frames {
        new_frames
            .push(None)
            .map_err(|_| Error::TooManyFrames { capacity: M })?;
    }
    if let Some(slot) = new_frames.first_mut() {
        *slot = Some(NewFrame {
            pose: start,
            isometry,
        });
    }
    for (object, o) in objects.iter().enumerate() {
        let isometry = o
            .pose
            .try_isometry()
            .map_err(|fault| Error::BadObjectPose { object, fault })?;
        // A matched object has a kind the program uses.
        let frame = matched.iter().position(|m| *m == Some(object));
        match frame.and_then(|f| new_frames.get_mut(f)) {
            Some(slot) => {
                *slot = Some(NewFrame {
                    pose: &o.pose,
                    isometry,
                });
            }
            None if !frames.iter().skip(1).any(|f| f.kind == o.kind) => {
                return Err(Error::UnknownObjectKind { object });
            }
            None => {}
        }
    }
    Ok(())
}

/// A two-frame transfer segment `seg` from frame `from` to frame `to` and the two
/// frames' maps.
struct TransferMaps<'a> {
    seg: &'a Segment,
    from: u8,
    to: u8,
    map_from: &'a PoseMap,
    map_to: &'a PoseMap,
}

/// The two-frame window of transfer `seg` and whether the speed bound had to be
/// given up for lack of reach. `None` only for a corrupt program.
fn choose_window<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
    transfer: &TransferMaps<'_>,
    window: &TransferWindow,
) -> Option<(Window, bool)> {
    let TransferMaps {
        seg,
        from,
        to,
        map_from,
        map_to,
    } = *transfer;
    let samples = program.samples();
    let time = |j: u32| samples.get(j as usize).map(|s| s.sample.t);
    let (a_tight, b_tight) = (seg.first.checked_sub(1)?, seg.last.checked_add(1)?);
    let a_min = seg.reach_first.saturating_sub(1);
    let b_max = seg
        .reach_last
        .saturating_add(1)
        .min(u32::try_from(samples.len()).ok()?.checked_sub(1)?);
    let make = |a: u32, b: u32| -> Option<Window> {
        Some(Window {
            from,
            to,
            a,
            b,
            t_a: time(a)?,
            t_b: time(b)?,
            progress: spatial_progress_ends(program, from, to, a, b),
        })
    };
    let (span_min, span_max) = (time(b_tight)? - time(a_tight)?, time(b_max)? - time(a_min)?);
    let need = match window {
        TransferWindow::Tight => return Some((make(a_tight, b_tight)?, false)),
        TransferWindow::Widest => return Some((make(a_min, b_max)?, false)),
        TransferWindow::SpeedBounded { speed_ratio } => {
            let motion = program.demo_motion();
            // The demonstration's own motion in the window adds to the correction's;
            // keep a margin so the sum stays under the ratio in practice.
            let budget = WINDOW_BUDGET_SHARE * (speed_ratio - 1.0);
            // The largest gap and turn between the two maps at the ends of the transfer.
            let (mut gap, mut turn): (f32, f32) = (0.0, 0.0);
            for j in [a_tight, b_tight] {
                let pose = &samples.get(j as usize)?.sample.pose;
                let (p, q) = (map_from.apply(pose).ok()?, map_to.apply(pose).ok()?);
                gap = gap.max(math::norm(&(p.point() - q.point())));
                turn = turn.max(p.try_rotation().ok()?.angle_to(&q.try_rotation().ok()?));
            }
            let t_linear = gap / (budget * motion.peak_speed);
            let t_angular = turn / (budget * motion.peak_angular_speed);
            // A zero budget or a motionless demonstration gives an infinite need: widest.
            let need = WINDOW_PEAK_RATE * t_linear.max(t_angular);
            if need.is_nan() {
                span_max
            } else {
                need
            }
        }
    };
    if need <= span_min {
        return Some((make(a_tight, b_tight)?, false));
    }
    if need >= span_max {
        return Some((make(a_min, b_max)?, need > span_max));
    }
    // Grow both sides by the same time; what one side lacks goes to the other.
    let half = 0.5 * (need - span_min);
    let (lo, hi) = (time(a_min)?, time(b_max)?);
    let mut t_a = time(a_tight)? - half;
    let mut t_b = time(b_tight)? + half;
    if t_a < lo {
        t_b += lo - t_a;
        t_a = lo;
    }
    if t_b > hi {
        t_a = (t_a - (t_b - hi)).max(lo);
        t_b = hi;
    }
    // Last sample at or before t_a, first at or after t_b.
    let a = last_at_or_before(samples, a_min, a_tight, t_a);
    let b = first_at_or_after(samples, b_tight, b_max, t_b);
    Some((make(a, b)?, false))
}

/// The last sample in `[lo, hi]` at or before `t` (`lo` when there is none).
fn last_at_or_before(samples: &[StoredSample], lo: u32, hi: u32, t: f32) -> u32 {
    first_where(samples, lo.saturating_add(1), hi.saturating_add(1), |s| {
        s > t
    })
    .saturating_sub(1)
}

/// The first sample in `[lo, hi]` at or after `t` (`hi` when there is none).
fn first_at_or_after(samples: &[StoredSample], lo: u32, hi: u32, t: f32) -> u32 {
    first_where(samples, lo, hi, |s| s >= t)
}

/// Bisection: the first index in `[lo, hi]` whose time is `past` (a predicate that
/// time order makes false, then true), `hi` when none is; an index beyond the samples
/// counts as past.
fn first_where(samples: &[StoredSample], lo: u32, hi: u32, past: impl Fn(f32) -> bool) -> u32 {
    let (mut lo, mut hi) = (lo, hi);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if samples.get(mid as usize).is_none_or(|s| past(s.sample.t)) {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    hi
}

/// Share of the speed budget `(speed_ratio - 1) * peak` a window's correction may use.
const WINDOW_BUDGET_SHARE: f32 = 0.75;
/// Fraction of the window given to each smooth ramp of the weight's rate.
pub(crate) const WINDOW_RAMP: f32 = 0.25;
/// Peak of `d weight / d s`: the rate is a plateau of this height with C1 ramps.
const WINDOW_PEAK_RATE: f32 = 1.0 / (1.0 - WINDOW_RAMP);

/// Weight of the following frame's map at fraction `s` of the window: 0 and 1 at
/// the ends with zero rate and zero rate change there, constant rate
/// [`WINDOW_PEAK_RATE`] in the middle (lower peak speed than a minimum-jerk
/// profile's 1.875 for the same window).
pub(crate) fn window_weight(s: f32) -> f32 {
    if !(s > 0.0) {
        return 0.0;
    }
    if s >= 1.0 {
        return 1.0;
    }
    // Integral of the ramp 3x^2 - 2x^3.
    let ramp = |x: f32| x * x * x * (1.0 - 0.5 * x);
    let (r, c) = (WINDOW_RAMP, WINDOW_PEAK_RATE);
    if s < r {
        c * r * ramp(s / r)
    } else if s > 1.0 - r {
        1.0 - c * r * ramp((1.0 - s) / r)
    } else {
        c * (0.5 * r + (s - r))
    }
}

fn frame_between(
    p: &Pose,
    s: &Pose,
    d_p: f32,
    d_s: f32,
    up: &Vector3<f32>,
) -> Option<TransferFrame> {
    let p_rotation = p.try_rotation().ok()?;
    transfer_frame(&p.point(), d_p, &s.point(), d_s, up, &p_rotation)
}

fn isometry(v: &TransferFrame) -> Isometry3<f32> {
    Isometry3::from_parts(Translation3::from(v.origin.coords), v.rotation)
}

/// For each frame `i >= 1`, the index of its object in `objects`: same name and kind
/// first, then the first unused object of the same kind. Entry 0 (`f_0`) is `None`.
fn match_objects<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
    objects: &[SceneObject],
) -> Result<Vec<Option<usize>, M>, Error> {
    let frames = program.frames();
    let mut matched: Vec<Option<usize>, M> = Vec::new();
    for _ in frames {
        matched
            .push(None)
            .map_err(|_| Error::TooManyFrames { capacity: M })?;
    }
    // First pass: kind and name; second: kind alone.
    let fits = |f: &Frame, o: &SceneObject, by_name: bool| {
        f.kind == o.kind && (!by_name || f.name == o.name)
    };
    for by_name in [true, false] {
        for i in 1..frames.len() {
            let (Some(frame), Some(None)) = (frames.get(i), matched.get(i)) else {
                continue;
            };
            // The cheap test first: a used object is not compared by name and kind.
            let found = objects
                .iter()
                .enumerate()
                .position(|(k, o)| !matched.contains(&Some(k)) && fits(frame, o, by_name));
            if let (Some(k), Some(slot)) = (found, matched.get_mut(i)) {
                *slot = Some(k);
            }
        }
    }
    Ok(matched)
}

/// Bytes of RAM per frame slot of an [`Adaptation`] (its map into the new scene and
/// its new pose).
pub const BYTES_PER_FRAME_MAP: usize = size_of::<PoseMap>() + size_of::<Pose>();
/// Bytes of RAM per segment slot of an [`Adapted`].
pub const BYTES_PER_SEGMENT_MAP: usize = size_of::<SegmentMap>();
/// Fixed bytes of an [`Adapted`] beyond its slots (program reference, settings,
/// report, lengths).
pub const ADAPTATION_OVERHEAD: usize = 72;
const _: () = assert!(BYTES_PER_FRAME_MAP == 92 && BYTES_PER_SEGMENT_MAP == 68);
const _: () = assert!(
    size_of::<Adapted<'static, 2000, 8, 32>>()
        <= 8 * BYTES_PER_FRAME_MAP + 32 * BYTES_PER_SEGMENT_MAP + ADAPTATION_OVERHEAD
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blend_shapes_hit_their_ends() {
        assert_eq!(BlendShape::NormalisedSigmoid.weight(0.0), 0.0);
        assert_eq!(BlendShape::NormalisedSigmoid.weight(1.0), 1.0);
        let paper0 = BlendShape::PaperSigmoid.weight(0.0);
        assert!((paper0 - 3.35e-4).abs() < 1e-5, "{paper0}");
        assert_eq!(BlendShape::Off.weight(0.3), 1.0);
    }

    #[test]
    fn window_weight_is_monotone_continuous_with_exact_ends() {
        assert_eq!(window_weight(0.0), 0.0);
        assert_eq!(window_weight(1.0), 1.0);
        assert_eq!(window_weight(f32::NAN), 0.0);
        let mut last = 0.0;
        for k in 1..=1000 {
            let s = k as f32 / 1000.0;
            let w = window_weight(s);
            assert!(w >= last, "not monotone at {s}");
            // Never steeper than the plateau rate.
            assert!(
                w - last <= WINDOW_PEAK_RATE / 1000.0 + 1e-5,
                "too steep at {s}"
            );
            last = w;
        }
        assert!((window_weight(0.5) - 0.5).abs() < 1e-6);
    }
}
