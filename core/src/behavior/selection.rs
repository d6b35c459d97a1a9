//! Whether a behavior can run in a scene, and why not: shared by the executive
//! (which adds what other behaviors hold) and by [`rank`] (a scene alone).

use heapless::Vec;
use serde::{Deserialize, Serialize};

use super::matching::{match_objects, Match, MatchConfig};
use super::{Descriptor, Reason};
use crate::method::program::{Name, SceneObject};
use crate::Error;

/// What other behaviors hold, as one behavior sees it.
pub(crate) struct Others<'a> {
    /// The behavior holding the gripper (holding an object in it), if another does.
    pub gripper: Option<&'a Name>,
    /// The behavior using scene object `k` (one of its latched frames), if another does.
    pub owner: &'a dyn Fn(usize) -> Option<&'a Name>,
}

impl Others<'_> {
    /// Nothing is held by anybody.
    pub(crate) const NONE: Others<'static> = Others {
        gripper: None,
        owner: &|_| None,
    };
}

/// A behavior's standing in a scene: its match and, per state from `from` on, the
/// first reason it cannot enter that state.
pub(crate) struct Readiness<const M: usize> {
    pub matched: Match<M>,
    /// Why state `from` cannot be entered (`None`: it can).
    pub now: Option<Reason>,
    /// The first state (from `from`) that cannot be entered and why; `None`: every
    /// remaining state's condition holds in this scene.
    pub blocked_at: Option<(u16, Reason)>,
}

/// The readiness of `descriptor` to enter (or go on with) state `from` in `scene`,
/// holding the object of frame `holding` in its gripper now.
pub(crate) fn readiness<const M: usize, const S: usize>(
    descriptor: &Descriptor<M, S>,
    scene: &[SceneObject],
    latched: &[Option<SceneObject>],
    from: u16,
    holding: Option<u8>,
    others: &Others<'_>,
    config: &MatchConfig,
) -> Result<Readiness<M>, Error> {
    let resources = &descriptor.resources;
    let excluded = |k: usize| (others.owner)(k).is_some();
    let matched = match_objects(resources, scene, latched, &excluded, config)?;
    let gripper_busy = match others.gripper {
        Some(by) if resources.gripper => Some(Reason::GripperHeldBy { by: by.clone() }),
        _ => None,
    };
    let mut blocked_at = None;
    for k in from..descriptor.machine.len() {
        let state = descriptor.machine.state(k);
        let conditions = state
            .map(|s| s.condition.frames.iter())
            .into_iter()
            .flatten();
        let mut reason = None;
        for &frame in conditions {
            // In the gripper: there by definition (perception may not see it in the
            // hand); for a later state, once it will have grasped it.
            let in_hand = if k == from {
                holding == Some(frame)
            } else {
                resources.held_after(k.saturating_sub(1)) == Some(frame)
            };
            let present = in_hand || matched.choice(frame).is_some_and(|c| c.object.is_some());
            if !present {
                reason = Some(missing(descriptor, scene, latched, frame, others));
                break;
            }
        }
        if let Some(reason) = reason {
            blocked_at = Some((k, reason));
            break;
        }
    }
    let now = match &blocked_at {
        Some((k, reason)) if *k == from => Some(reason.clone()),
        _ => gripper_busy.clone(),
    };
    let blocked_at = match (blocked_at, gripper_busy) {
        (None, Some(reason)) => Some((from, reason)),
        (blocked, _) => blocked,
    };
    Ok(Readiness {
        matched,
        now,
        blocked_at,
    })
}

/// Why `frame` has no object: an object of its kind used by another behavior, or
/// none there (named by the latched object, the required name, or the kind).
fn missing<const M: usize, const S: usize>(
    descriptor: &Descriptor<M, S>,
    scene: &[SceneObject],
    latched: &[Option<SceneObject>],
    frame: u8,
    others: &Others<'_>,
) -> Reason {
    let resources = &descriptor.resources;
    let index = resources.objects.iter().position(|n| n.frame == frame);
    let need = index.and_then(|i| resources.objects.get(i));
    let latched = index.and_then(|i| latched.get(i)).and_then(Option::as_ref);
    let wanted = |o: &SceneObject| match (latched, need) {
        (Some(l), _) => o.kind == l.kind && o.name == l.name,
        (None, Some(n)) => o.kind == n.kind && (!n.name_required || o.name == n.name),
        (None, None) => false,
    };
    let busy = scene
        .iter()
        .enumerate()
        .filter(|(_, o)| wanted(o))
        .find_map(|(k, o)| (others.owner)(k).map(|by| (o.name.clone(), by.clone())));
    if let Some((object, by)) = busy {
        return Reason::ObjectBusy { object, by };
    }
    let object = match (latched, need) {
        (Some(l), _) => l.name.clone(),
        (None, Some(n)) if n.name_required => n.name.clone(),
        (None, Some(n)) => n.kind.clone(),
        (None, None) => Name::new(),
    };
    Reason::Missing { object }
}

/// How far a behavior gets in a scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Standing {
    /// Every state's condition holds: it can run to the end.
    Ready,
    /// It can start and make progress with its objects, then waits.
    Partial,
    /// It cannot enter a state that needs an object.
    Blocked,
}

/// One behavior's verdict in a scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Verdict<const M: usize> {
    /// Index of the behavior in the slice given to [`rank`].
    pub behavior: usize,
    /// How far it gets.
    pub standing: Standing,
    /// The first state it cannot enter and why (`None` when [`Standing::Ready`]).
    pub blocked: Option<(u16, Reason)>,
    /// Its objects in the scene.
    pub matched: Match<M>,
}

/// Ranks `behaviors` in `scene`: [`Standing::Ready`] before `Partial` before
/// `Blocked`; within a standing, the behavior that uses more objects first (the more
/// specific task for this scene), then the lower relation cost, then the earlier
/// index. Every verdict says why its behavior cannot (fully) run. O(B) matchings.
pub fn rank<const B: usize, const M: usize, const S: usize>(
    behaviors: &[Descriptor<M, S>],
    scene: &[SceneObject],
    config: &MatchConfig,
) -> Result<Vec<Verdict<M>, B>, Error> {
    let mut verdicts: Vec<Verdict<M>, B> = Vec::new();
    for (behavior, descriptor) in behaviors.iter().enumerate() {
        let r = readiness(descriptor, scene, &[], 0, None, &Others::NONE, config)?;
        let standing = match &r.blocked_at {
            None => Standing::Ready,
            Some((k, _)) if descriptor.first_object_state().is_some_and(|f| *k > f) => {
                Standing::Partial
            }
            Some(_) => Standing::Blocked,
        };
        verdicts
            .push(Verdict {
                behavior,
                standing,
                blocked: r.blocked_at,
                matched: r.matched,
            })
            .map_err(|_| Error::TooManyBehaviors { capacity: B })?;
    }
    let objects = |v: &Verdict<M>| {
        behaviors
            .get(v.behavior)
            .map_or(0, |d| d.resources.objects.len())
    };
    verdicts.sort_unstable_by(|a, b| {
        a.standing
            .cmp(&b.standing)
            .then(objects(b).cmp(&objects(a)))
            .then(a.matched.cost.total_cmp(&b.matched.cost))
            .then(a.behavior.cmp(&b.behavior))
    });
    Ok(verdicts)
}

/// Whether `a` and `b` are contradictory demonstrations: the same objects (kinds,
/// required names, as multisets), the same use of the gripper and the same first
/// condition, so that no scene lets selection tell them apart. Say so when storing
/// the second one.
pub fn contradictory<const M: usize, const S: usize>(
    a: &Descriptor<M, S>,
    b: &Descriptor<M, S>,
) -> bool {
    let key = |d: &Descriptor<M, S>, n: &super::ObjectNeed| {
        let name = if n.name_required {
            Some(n.name.clone())
        } else {
            None
        };
        (
            n.kind.clone(),
            name,
            d.resources.holds.iter().any(|h| h.frame == n.frame),
        )
    };
    let count = |d: &Descriptor<M, S>, k: &(Name, Option<Name>, bool)| {
        d.resources
            .objects
            .iter()
            .filter(|n| key(d, n) == *k)
            .count()
    };
    let same_objects = a.resources.objects.len() == b.resources.objects.len()
        && a.resources
            .objects
            .iter()
            .all(|n| count(a, &key(a, n)) == count(b, &key(a, n)));
    let first_kinds = |d: &Descriptor<M, S>| {
        let mut kinds: [Option<Name>; 2] = [None, None];
        let first = d.first_object_state().and_then(|k| d.machine.state(k));
        let frames = first
            .map(|s| s.condition.frames.iter())
            .into_iter()
            .flatten();
        for (kind, frame) in kinds.iter_mut().zip(frames) {
            *kind = d.resources.need(*frame).map(|n| n.kind.clone());
        }
        kinds.sort_unstable();
        kinds
    };
    same_objects && a.resources.gripper == b.resources.gripper && first_kinds(a) == first_kinds(b)
}
