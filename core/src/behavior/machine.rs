//! The paper's Mealy machine of a behavior: one state per segment.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use crate::method::program::{Program, SegmentKind};
use crate::Error;

/// The transition condition `c_k`: the object frames whose objects must be present
/// to enter state `k`. `{f_k}` for an object segment, `{f_k, f_k+1}` for a transfer;
/// the start frame `f_0` is made from no object, so it contributes the empty
/// condition `ε` (an object segment of `f_0` has an empty condition).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Condition {
    /// Object frame indices (`>= 1`), at most two.
    pub frames: Vec<u8, 2>,
}

/// The action `a_k = <T_k>_{f_k}`: the segment's sub-trajectory in its frame, as the
/// range of the program's samples (the device holds the program and adapts them).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Action {
    /// What the samples are tied to.
    pub kind: SegmentKind,
    /// First sample index.
    pub first: u32,
    /// Last sample index (inclusive).
    pub last: u32,
    /// Demonstrated duration from the first to the last sample, seconds.
    pub duration: f32,
}

/// State `s_k` of the machine with the condition to enter it and its action.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct State {
    /// Condition `c_k` to enter the state.
    pub condition: Condition,
    /// Action `a_k` the state outputs.
    pub action: Action,
}

/// `B = [S, C, A, δ, ω, s_0, s_F]` of one program: `states[k]` is `s_k` with `c_k`
/// and `a_k`; `s_0 = states[0]`, `s_F` is the state after the last (`k = len`).
/// `δ(s_k, c_{k+1}) = s_{k+1}` and `ω(s_k, c_{k+1}) = a_{k+1}` when `c_{k+1}` holds;
/// otherwise the machine stays at the boundary (no action): the executive's pause.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Machine<const S: usize> {
    /// The states in execution order.
    pub states: Vec<State, S>,
}

impl<const S: usize> Machine<S> {
    /// The machine of `program`. O(segments). [`Error::TooManySegments`] when `S` is
    /// too small.
    pub fn of<const N: usize, const PM: usize, const PS: usize>(
        program: &Program<N, PM, PS>,
    ) -> Result<Self, Error> {
        let mut states = Vec::new();
        for (k, seg) in program.segments().iter().enumerate() {
            let mut frames = Vec::new();
            let wanted = match seg.kind {
                SegmentKind::Object { frame } => [frame, 0],
                SegmentKind::Transfer { from, to } => [from, to],
            };
            for frame in wanted.into_iter().filter(|f| *f >= 1) {
                frames
                    .push(frame)
                    .map_err(|_| Error::CorruptProgram { at: k })?;
            }
            let time = |j: u32| program.samples().get(j as usize).map(|s| s.sample.t);
            let duration = match (time(seg.first), time(seg.last)) {
                (Some(a), Some(b)) => b - a,
                _ => return Err(Error::CorruptProgram { at: k }),
            };
            states
                .push(State {
                    condition: Condition { frames },
                    action: Action {
                        kind: seg.kind,
                        first: seg.first,
                        last: seg.last,
                        duration,
                    },
                })
                .map_err(|_| Error::TooManySegments { capacity: S })?;
        }
        Ok(Machine { states })
    }

    /// State `k`, `None` at or past `s_F`.
    pub fn state(&self, k: u16) -> Option<&State> {
        self.states.get(usize::from(k))
    }

    /// Number of states before `s_F`.
    pub fn len(&self) -> u16 {
        u16::try_from(self.states.len()).unwrap_or(u16::MAX)
    }

    /// Whether the machine has no state (an empty program).
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }
}
