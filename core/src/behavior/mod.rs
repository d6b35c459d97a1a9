//! Behaviors: taught programs kept as Mealy machines with resources, chosen by the
//! scene and run segment by segment (the paper's Sec. III-D).
//!
//! A behavior `B = [S, C, A, δ, ω, s_0, s_F]` maps onto the types as follows:
//!
//! | paper | here |
//! |---|---|
//! | `S`, one state per segment | [`Machine::states`], `states[k]` = `s_k` |
//! | `s_0`, `s_F` | `states[0]`; the state after the last ([`Machine::len`]) |
//! | `C`, `c_k = {f_k, [f_k+1]}` | [`State::condition`] ([`Condition::frames`]: the object frames whose objects must be present; `f_0` is `ε`) |
//! | `A`, `a_k = <T_k>_{f_k}` | [`State::action`] ([`Action`]: the segment's sample range, adapted by the device from the program it keeps) |
//! | `δ(s_k, c) = s_{k+1}` when `c_{k+1}` holds | [`Executive::poll`] entering the next segment ([`Decision::Run`]); otherwise it pauses at the boundary ([`EventKind::Paused`]) |
//! | `ω(s_k, c) = a_{k+1}` | the segment named by [`Decision::Run`] |
//! | the matching of the paper's ref. 22 | [`match_objects`] (rule in [`matching`]) |
//! | resources, preemption | [`Resources`] (objects, gripper, holds) and the [`Executive`] |
//!
//! Driving the [`Executive`] from a controller (sans-IO; the controller owns the
//! programs, the adaptations and the setpoint stream):
//! - on a request or cancel: [`Executive::request`] / [`Executive::cancel`], then
//!   [`Executive::poll`];
//! - on a scene update, at the end of a segment (its last setpoint sent), at the
//!   end of a deceleration: [`Executive::poll`] with the complete
//!   scene and [`ArmStatus`]; between those, the running segment streams on and
//!   nothing changes (polling every tick is allowed, and costs one matching per
//!   waiting behavior);
//! - on [`Decision::Run`] with a new [`Entry`]: adapt (or update from that segment)
//!   the behavior's program with [`Executive::start_pose`] and
//!   [`Executive::objects_for`], as the entry says; on [`Decision::Decelerate`]:
//!   decelerate along the path, gripper unchanged; on [`Decision::Idle`]: hold;
//! - after each poll: drain [`Executive::pop_event`] into the event stream.
//!
//! A [`Descriptor`] (name, resources, machine) is all the executive keeps of a
//! behavior: the device keeps the programs themselves (in flash slots) and computes
//! the setpoints. [`rank`] says which behaviors a scene allows and why the others
//! cannot run; [`contradictory`] finds two behaviors no scene can tell apart.

mod conductor;
mod executive;
mod machine;
pub mod matching;
mod resources;
mod selection;

pub use conductor::{run_time, Conductor, AT_POSE};
pub use executive::{ArmStatus, Decision, Entry, Event, EventKind, Executive, Phase, Progress};
pub use machine::{Action, Condition, Machine, State};
pub use matching::{chosen_objects, match_objects, Choice, Match, MatchConfig, Rule};
pub use resources::{GraspConfig, GripEdge, GripTracker, Hold, ObjectNeed, Resources};
pub use selection::{contradictory, rank, Standing, Verdict};

use serde::{Deserialize, Serialize};

use crate::method::program::{Name, Program, SegmentKind};
use crate::Error;

/// What the executive keeps of a behavior.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Descriptor<const M: usize, const S: usize> {
    /// Name (at most 15 bytes), e.g. `stir`.
    pub name: Name,
    /// What it needs.
    pub resources: Resources<M, S>,
    /// Its Mealy machine.
    pub machine: Machine<S>,
}

impl<const M: usize, const S: usize> Descriptor<M, S> {
    /// The descriptor of `program` under `name`.
    pub fn of<const N: usize, const PM: usize, const PS: usize>(
        name: Name,
        program: &Program<N, PM, PS>,
        grasp: &GraspConfig,
    ) -> Result<Self, Error> {
        Ok(Descriptor {
            name,
            resources: Resources::of_with(program, grasp)?,
            machine: Machine::of(program)?,
        })
    }

    /// The first state whose condition needs an object.
    pub fn first_object_state(&self) -> Option<u16> {
        let k = self
            .machine
            .states
            .iter()
            .position(|s| !s.condition.frames.is_empty())?;
        u16::try_from(k).ok()
    }

    fn frame_label(&self, frame: u8) -> &str {
        match self.resources.need(frame) {
            Some(n) => n.name.as_str(),
            None => "start",
        }
    }
}

/// `name: resources`, then one line per state: condition, action, what is held.
impl<const M: usize, const S: usize> core::fmt::Display for Descriptor<M, S> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let r = &self.resources;
        write!(f, "behavior `{}`: arm", self.name)?;
        if r.gripper {
            write!(f, ", gripper")?;
        }
        for n in &r.objects {
            let rule = if n.name_required { "named" } else { "any" };
            write!(f, ", f_{} {} `{}` ({rule})", n.frame, n.kind, n.name)?;
        }
        writeln!(f)?;
        for (k, state) in self.machine.states.iter().enumerate() {
            write!(f, "  s_{k}: c = {{")?;
            for (i, frame) in state.condition.frames.iter().enumerate() {
                let sep = if i == 0 { "" } else { ", " };
                write!(f, "{sep}{}", self.frame_label(*frame))?;
            }
            if state.condition.frames.is_empty() {
                write!(f, "ε")?;
            }
            let a = &state.action;
            write!(f, "}}  a = samples {}..={} ", a.first, a.last)?;
            match a.kind {
                SegmentKind::Object { frame } => write!(f, "in {}", self.frame_label(frame))?,
                SegmentKind::Transfer { from, to } => write!(
                    f,
                    "from {} to {}",
                    self.frame_label(from),
                    self.frame_label(to)
                )?,
            }
            write!(f, " ({:.2} s)", a.duration)?;
            let k = u16::try_from(k).unwrap_or(u16::MAX);
            for h in r.holds.iter().filter(|h| h.held_during(k)) {
                let what = if h.grasp == k {
                    "grasps"
                } else if h.release == Some(k) {
                    "releases"
                } else {
                    "holds"
                };
                write!(f, "  {what} {}", self.frame_label(h.frame))?;
            }
            writeln!(f)?;
        }
        writeln!(f, "  s_F: done")
    }
}

/// Why a behavior cannot enter a state (or take the arm).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Reason {
    /// No object for a frame of the condition: named by the latched object, the
    /// required name, or else the kind.
    Missing {
        /// The object (or kind) waited for.
        object: Name,
    },
    /// The object is there but another behavior uses it.
    ObjectBusy {
        /// The object.
        object: Name,
        /// The behavior using it.
        by: Name,
    },
    /// The behavior needs the gripper and another holds an object in it.
    GripperHeldBy {
        /// The behavior holding the gripper.
        by: Name,
    },
    /// Another behavior has the arm: it runs a segment, or was chosen first (higher
    /// priority, at its boundary, or requested earlier).
    ArmBusy {
        /// That behavior.
        by: Name,
    },
}

impl core::fmt::Display for Reason {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Reason::Missing { object } => write!(f, "waiting for `{object}`"),
            Reason::ObjectBusy { object, by } => write!(f, "`{object}` used by `{by}`"),
            Reason::GripperHeldBy { by } => write!(f, "gripper held by `{by}`"),
            Reason::ArmBusy { by } => write!(f, "arm busy with `{by}`"),
        }
    }
}
