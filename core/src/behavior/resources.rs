//! What a behavior needs: its object frames, the gripper, and what it holds when.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use crate::method::program::{Name, Program, SegmentKind};
use crate::Error;

/// How grasps and releases are read from the gripper channel.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GraspConfig {
    /// A grasp is the opening falling by more than this (metres) below the widest
    /// opening since the last release; a release is it rising by more than this above
    /// the narrowest opening since the grasp. The hysteresis keeps sensor noise and
    /// slow drift from reading as grasps.
    pub threshold: f32,
}

impl Default for GraspConfig {
    /// 1 cm: well above tremor, well below a real grasp (8 cm to 1.2 cm in `synth`).
    fn default() -> Self {
        GraspConfig { threshold: 0.01 }
    }
}

/// An object a behavior needs: one per object frame of its program.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ObjectNeed {
    /// Frame index in the program (`>= 1`).
    pub frame: u8,
    /// Kind of the demonstrated object.
    pub kind: Name,
    /// Name of the demonstrated object.
    pub name: Name,
    /// `false` (what [`Resources::of`] extracts): any object of `kind` will do, and
    /// one named `name` is preferred when present. `true`: only an object named `name`
    /// (and of `kind`) will do; set by whoever stores the behavior (e.g. the user at
    /// push time), since one demonstration cannot tell which the user meant.
    pub name_required: bool,
    /// The frame's origin in the demonstration (world, metres): matching keeps the
    /// demonstrated distances between frames.
    pub position: [f32; 3],
}

/// The object of frame `frame` is held from segment `grasp` (where the gripper
/// closed) to segment `release` (where it opened again), both inclusive.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Hold {
    /// Frame of the held object (`>= 1`).
    pub frame: u8,
    /// Segment of the grasp (an object segment of `frame`).
    pub grasp: u16,
    /// Segment of the release; `None`: still held when the program ends.
    pub release: Option<u16>,
    /// Sample of the grasp (the first sample closed past the threshold).
    pub grasp_sample: u32,
    /// Sample of the release, likewise.
    pub release_sample: Option<u32>,
}

impl Hold {
    /// Whether the object is in the gripper at the boundary after segment `k`
    /// (grasped in or before `k`, released after it).
    pub fn held_after(&self, k: u16) -> bool {
        self.grasp <= k && self.release.is_none_or(|r| r > k)
    }

    /// Whether the object is in the gripper during some part of segment `k`.
    pub fn held_during(&self, k: u16) -> bool {
        self.grasp <= k && self.release.is_none_or(|r| r >= k)
    }

    /// Whether the object is in the gripper at sample `j`.
    pub fn held_at(&self, j: u32) -> bool {
        self.grasp_sample <= j && self.release_sample.is_none_or(|r| r > j)
    }
}

/// The resources of a behavior, extracted from its program. `M` bounds the object
/// frames (a program with `M` frames has at most `M - 1`), `S` the holds (at most one
/// per segment).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Resources<const M: usize, const S: usize> {
    /// The object frames `f_1 ..`, in frame order.
    pub objects: Vec<ObjectNeed, M>,
    /// Whether the program operates the gripper (its opening changes by more than the
    /// grasp threshold).
    pub gripper: bool,
    /// What is held when, in time order.
    pub holds: Vec<Hold, S>,
}

/// A closing or an opening of the gripper, as [`GripTracker`] reads it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum GripEdge {
    /// The opening fell by more than the threshold below the widest since it opened.
    Closed,
    /// The opening rose by more than the threshold above the narrowest since it closed.
    Opened,
}

/// The gripper's opening read one value at a time with the hysteresis of
/// [`GraspConfig`]: what the program's grasps are extracted with, and what a
/// simulated gripper closes with.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GripTracker {
    threshold: f32,
    closed: bool,
    /// The widest opening since it opened, or the narrowest since it closed.
    extreme: f32,
}

impl GripTracker {
    /// Open at `opening`.
    pub fn new(config: &GraspConfig, opening: f32) -> Self {
        GripTracker {
            threshold: config.threshold,
            closed: false,
            extreme: opening,
        }
    }

    /// Whether it is closed.
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Takes the next opening; the edge it makes, if any.
    pub fn step(&mut self, opening: f32) -> Option<GripEdge> {
        let (edge, extreme) = match self.closed {
            false if opening < self.extreme - self.threshold => (Some(GripEdge::Closed), opening),
            false => (None, self.extreme.max(opening)),
            true if opening > self.extreme + self.threshold => (Some(GripEdge::Opened), opening),
            true => (None, self.extreme.min(opening)),
        };
        if edge.is_some() {
            self.closed = !self.closed;
        }
        self.extreme = extreme;
        edge
    }
}

impl<const M: usize, const S: usize> Resources<M, S> {
    /// [`Resources::of_with`] the default [`GraspConfig`].
    pub fn of<const N: usize, const PM: usize, const PS: usize>(
        program: &Program<N, PM, PS>,
    ) -> Result<Self, Error> {
        Self::of_with(program, &GraspConfig::default())
    }

    /// Extracts the resources of `program`. O(n). A grasp is a closing (see
    /// [`GraspConfig`]) inside an object segment of an object frame; a closing
    /// elsewhere holds nothing. Errors: [`Error::TooManyFrames`] /
    /// [`Error::TooManySegments`] when `M` / `S` are too small, [`Error::BadThreshold`]
    /// for a threshold that is not finite and positive, [`Error::CorruptProgram`].
    pub fn of_with<const N: usize, const PM: usize, const PS: usize>(
        program: &Program<N, PM, PS>,
        config: &GraspConfig,
    ) -> Result<Self, Error> {
        if !(config.threshold.is_finite() && config.threshold > 0.0) {
            return Err(Error::BadThreshold { frame: 0 });
        }
        let mut resources = Self::of_frames(program)?;
        if program.has_gripper() {
            resources.scan_gripper(program, config.threshold)?;
        }
        Ok(resources)
    }

    /// The object frames of `program` only, no grasps (`gripper` false, `holds`
    /// empty): what matching a scene to the program needs. O(m). Errors:
    /// [`Error::TooManyFrames`] when `M` is too small.
    pub fn of_frames<const N: usize, const PM: usize, const PS: usize>(
        program: &Program<N, PM, PS>,
    ) -> Result<Self, Error> {
        let mut objects = Vec::new();
        for (i, f) in program.frames().iter().enumerate().skip(1) {
            let frame = u8::try_from(i).map_err(|_| Error::TooManyFrames { capacity: M })?;
            objects
                .push(ObjectNeed {
                    frame,
                    kind: f.kind.clone(),
                    name: f.name.clone(),
                    name_required: false,
                    position: f.pose.position,
                })
                .map_err(|_| Error::TooManyFrames { capacity: M })?;
        }
        Ok(Resources {
            objects,
            gripper: false,
            holds: Vec::new(),
        })
    }

    fn scan_gripper<const N: usize, const PM: usize, const PS: usize>(
        &mut self,
        program: &Program<N, PM, PS>,
        threshold: f32,
    ) -> Result<(), Error> {
        let first = program.samples().first().map_or(0.0, |s| s.sample.gripper);
        let mut grip = GripTracker::new(&GraspConfig { threshold }, first);
        // Whether the closing being recorded is on an object of the program.
        let mut holding = false;
        let mut lowest = first;
        let mut highest = first;
        for (j, stored) in program.samples().iter().enumerate() {
            let g = stored.sample.gripper;
            lowest = lowest.min(g);
            highest = highest.max(g);
            let segment = stored.segment;
            let sample = u32::try_from(j).map_err(|_| Error::CorruptProgram { at: j })?;
            let seg = program
                .segments()
                .get(usize::from(segment))
                .ok_or(Error::CorruptProgram { at: j })?;
            match grip.step(g) {
                Some(GripEdge::Closed) => {
                    if let SegmentKind::Object { frame } = seg.kind {
                        if frame >= 1 {
                            self.holds
                                .push(Hold {
                                    frame,
                                    grasp: segment,
                                    release: None,
                                    grasp_sample: sample,
                                    release_sample: None,
                                })
                                .map_err(|_| Error::TooManySegments { capacity: S })?;
                            holding = true;
                        }
                    }
                }
                Some(GripEdge::Opened) => {
                    if let (true, Some(hold)) = (holding, self.holds.last_mut()) {
                        hold.release = Some(segment);
                        hold.release_sample = Some(sample);
                    }
                    holding = false;
                }
                None => {}
            }
        }
        self.gripper = highest - lowest > threshold;
        Ok(())
    }

    /// The need of frame `frame` (`>= 1`).
    pub fn need(&self, frame: u8) -> Option<&ObjectNeed> {
        self.objects.iter().find(|n| n.frame == frame)
    }

    /// The frame held at the boundary after segment `k`, if any.
    pub fn held_after(&self, k: u16) -> Option<u8> {
        self.holds.iter().find(|h| h.held_after(k)).map(|h| h.frame)
    }

    /// The frame held at sample `j`, if any.
    pub fn held_at(&self, j: u32) -> Option<u8> {
        self.holds.iter().find(|h| h.held_at(j)).map(|h| h.frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::learn::learn;
    use crate::method::pose::Pose;
    use crate::method::program::{DemoSample, LearnConfig, SceneObject};

    const Q: [f32; 4] = [1.0, 0.0, 0.0, 0.0];

    /// Start at x = 0, over to an object at x = 1 and back; `gripper(j)` per sample.
    fn program(gripper: impl Fn(usize) -> f32) -> Program<400, 4, 16> {
        let x = |j: usize| match j {
            0..100 => 0.0,
            100..150 => (j - 100) as f32 / 50.0,
            150..250 => 1.0,
            250..300 => 1.0 - (j - 250) as f32 / 50.0,
            _ => 0.0,
        };
        let demo: Vec<DemoSample, 400> = (0..400)
            .map(|j| DemoSample {
                t: j as f32 * 0.01,
                pose: Pose {
                    position: [x(j), 0.0, 0.1],
                    orientation: Q,
                },
                gripper: gripper(j),
            })
            .collect();
        let object = SceneObject {
            name: Name::try_from("cube").unwrap(),
            kind: Name::try_from("cube").unwrap(),
            pose: Pose {
                position: [1.0, 0.0, 0.1],
                orientation: Q,
            },
            radius: 0.05,
            d_max: None,
            d_blend: None,
        };
        let mut p = Program::new();
        learn(&demo, &[object], &LearnConfig::default(), &mut p).unwrap();
        p.set_has_gripper(true);
        p
    }

    #[test]
    fn a_closing_at_the_object_is_a_grasp_and_noise_below_the_threshold_is_not() {
        // Wiggles of 5 mm everywhere, a close to 1 cm at sample 200, open at 350.
        let p = program(|j| {
            let wiggle = if j % 7 == 0 { 0.005 } else { 0.0 };
            (if (200..350).contains(&j) { 0.01 } else { 0.08 }) - wiggle
        });
        let r = Resources::<4, 16>::of(&p).unwrap();
        assert!(r.gripper);
        assert_eq!(r.holds.len(), 1);
        let h = r.holds[0];
        assert_eq!(h.frame, 1);
        assert_eq!(h.grasp_sample, 200);
        assert_eq!(h.release_sample, Some(350));
        assert_eq!(
            p.segments()[usize::from(h.grasp)].kind,
            SegmentKind::Object { frame: 1 }
        );
        assert_eq!(p.samples()[350].segment, h.release.unwrap());
        assert!(h.held_after(h.grasp) && !h.held_after(h.release.unwrap()));
    }

    #[test]
    fn a_closing_away_from_objects_holds_nothing() {
        // Closed at the start (f_0), opened there again.
        let p = program(|j| if (20..80).contains(&j) { 0.01 } else { 0.08 });
        let r = Resources::<4, 16>::of(&p).unwrap();
        assert!(r.gripper, "it operates the gripper");
        assert!(r.holds.is_empty());
        // Never closed: no gripper use.
        let p = program(|_| 0.08);
        assert!(!Resources::<4, 16>::of(&p).unwrap().gripper);
    }

    #[test]
    fn capacities_and_thresholds_are_errors_not_panics() {
        let p = program(|j| if j >= 200 { 0.01 } else { 0.08 });
        assert_eq!(
            Resources::<0, 16>::of(&p),
            Err(Error::TooManyFrames { capacity: 0 })
        );
        assert_eq!(
            Resources::<4, 0>::of(&p),
            Err(Error::TooManySegments { capacity: 0 })
        );
        let bad = GraspConfig {
            threshold: f32::NAN,
        };
        assert_eq!(
            Resources::<4, 16>::of_with(&p, &bad),
            Err(Error::BadThreshold { frame: 0 })
        );
        // Held to the end: no release.
        let r = Resources::<4, 16>::of(&p).unwrap();
        assert_eq!(r.holds[0].release, None);
        assert_eq!(r.held_after(u16::MAX - 1), Some(1));
    }
}
