//! Which scene object each object frame of a behavior takes.
//!
//! Rule, per frame, in this order:
//! 1. a *latched* frame (see [`crate::behavior::Executive`]) keeps the object it
//!    latched, by name: its pose is the latched one, the scene only says whether the
//!    object is still there;
//! 2. an object of the frame's kind with the frame's name, when one is present (and
//!    only such an object when the need is [`ObjectNeed::name_required`]);
//! 3. otherwise any object of the frame's kind. With several candidates the
//!    assignment taken is the one that, first, matches the most frames, then keeps
//!    the demonstrated pairwise distances between the frames closest (the sum over
//!    matched pairs of `| |o_i - o_j| - |d_i - d_j| |`), then comes first in frame
//!    order and scene order. Frames never share an object.
//!
//! Objects whose kind no frame uses are ignored ([`Match::ignored`] lists them) or,
//! with [`MatchConfig::strict`], refused with [`Error::UnknownObjectKind`].
//!
//! Cost, for `m` frames and `k` scene objects: `O(m k)` to find each frame's
//! candidates, then a depth-first search over the assignments, pruned when it cannot
//! beat the best so far, at most `prod_i c_i` leaves (`c_i` the candidates of frame
//! `i`), each node `O(k + m)`: `O(k^m (k + m))` in the worst case (several frames of
//! one kind in a crowded scene), `O(m (k + m))` when every frame has one candidate.
//! [`MatchConfig::budget`] caps the nodes visited; past it the best assignment found
//! so far is kept (the first one found is the greedy one in scene order) and
//! [`Match::exhaustive`] is `false`. No allocation; the recursion is `m` deep.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use super::resources::{ObjectNeed, Resources};
use crate::math;
use crate::method::program::SceneObject;
use crate::Error;

/// Matching settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MatchConfig {
    /// Refuse a scene holding an object of a kind no frame uses (the old
    /// [`crate::adapt`] behaviour) instead of ignoring it.
    pub strict: bool,
    /// Search nodes at most (each `O(m)`).
    pub budget: u32,
}

impl Default for MatchConfig {
    /// Lenient, 4096 nodes (every assignment of 4 frames among 8 objects of their kind).
    fn default() -> Self {
        MatchConfig {
            strict: false,
            budget: 4096,
        }
    }
}

/// How a frame got its object.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Rule {
    /// The frame is latched and its object is in the scene.
    Latched,
    /// The object has the frame's name.
    Name,
    /// The only candidate of the frame's kind.
    Only,
    /// Chosen among several by the demonstrated distances.
    Relations,
    /// No candidate: the frame has no object.
    Missing,
}

/// The choice for one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Choice {
    /// Frame index (`>= 1`).
    pub frame: u8,
    /// Index of the object in the scene, if any.
    pub object: Option<u16>,
    /// Why this object.
    pub rule: Rule,
    /// How many scene objects could have been taken (before excluding the ones other
    /// frames took).
    pub candidates: u16,
}

/// The assignment of a behavior's object frames in a scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Match<const M: usize> {
    /// One choice per object frame, in the order of [`Resources::objects`].
    pub choices: Vec<Choice, M>,
    /// The relation cost of the assignment, metres.
    pub cost: f32,
    /// Whether every assignment was considered (the budget was not reached).
    pub exhaustive: bool,
}

impl<const M: usize> Match<M> {
    /// The choice for frame `frame`.
    pub fn choice(&self, frame: u8) -> Option<&Choice> {
        self.choices.iter().find(|c| c.frame == frame)
    }

    /// The scene objects (index, object) whose kind no frame of `resources` uses.
    pub fn ignored<'a, const S: usize>(
        resources: &'a Resources<M, S>,
        scene: &'a [SceneObject],
    ) -> impl Iterator<Item = (usize, &'a SceneObject)> + 'a {
        scene
            .iter()
            .enumerate()
            .filter(|(_, o)| !resources.objects.iter().any(|n| n.kind == o.kind))
    }
}

/// The scene objects [`match_objects`] chooses for the object frames of `resources`
/// (nothing latched or excluded), in frame order, each under its frame's name so that
/// [`crate::adapt`] takes it for that frame: the one rule by which the host's `adapt`
/// and the device's `run` pick a scene's objects. Objects of kinds no frame uses are
/// left out (ignored, or refused with [`MatchConfig::strict`]). Errors: those of
/// [`match_objects`], [`Error::TooManyFrames`] when `K` is too small.
pub fn chosen_objects<const M: usize, const S: usize, const K: usize>(
    resources: &Resources<M, S>,
    scene: &[SceneObject],
    config: &MatchConfig,
) -> Result<(Match<M>, Vec<SceneObject, K>), Error> {
    let matched = match_objects(resources, scene, &[], &|_| false, config)?;
    let mut objects = Vec::new();
    for (need, choice) in resources.objects.iter().zip(&matched.choices) {
        let Some(object) = choice.object.and_then(|k| scene.get(usize::from(k))) else {
            continue;
        };
        objects
            .push(SceneObject {
                name: need.name.clone(),
                ..object.clone()
            })
            .map_err(|_| Error::TooManyFrames { capacity: K })?;
    }
    Ok((matched, objects))
}

/// Matches the object frames of `resources` in `scene`. `latched[i]` (same order as
/// `resources.objects`; shorter slices mean "not latched") is the object frame `i`
/// latched; `excluded(k)` says that scene object `k` is not available (another
/// behavior uses it). Errors: [`Error::BadObjectPose`], [`Error::UnknownObjectKind`]
/// (strict only), [`Error::TooManyFrames`] when `M` is too small.
pub fn match_objects<const M: usize, const S: usize>(
    resources: &Resources<M, S>,
    scene: &[SceneObject],
    latched: &[Option<SceneObject>],
    excluded: &dyn Fn(usize) -> bool,
    config: &MatchConfig,
) -> Result<Match<M>, Error> {
    for (object, o) in scene.iter().enumerate() {
        o.pose
            .check()
            .map_err(|fault| Error::BadObjectPose { object, fault })?;
        if config.strict && !resources.objects.iter().any(|n| n.kind == o.kind) {
            return Err(Error::UnknownObjectKind { object });
        }
    }
    let full = Error::TooManyFrames { capacity: M };
    let mut search = Search::<M> {
        needs: &resources.objects,
        scene,
        latched,
        excluded,
        by_name: Vec::new(),
        current: Vec::new(),
        best: Vec::new(),
        best_key: None,
        nodes: 0,
        budget: config.budget,
    };
    for need in &resources.objects {
        let by_name = search.by_name(need);
        search.by_name.push(by_name).map_err(|_| full)?;
    }
    search.visit(0, 0, 0.0)?;
    let cost = search.best_key.map_or(0.0, |(_, c)| c);
    let exhaustive = search.nodes <= search.budget;
    let mut choices = Vec::new();
    for (i, need) in resources.objects.iter().enumerate() {
        let object = search.best.get(i).copied().flatten();
        let candidates = (0..scene.len()).filter(|&k| search.takes(i, k)).count();
        let rule = match (object, latched.get(i).and_then(Option::as_ref)) {
            (None, _) => Rule::Missing,
            (Some(_), Some(_)) => Rule::Latched,
            (Some(k), None)
                if scene
                    .get(usize::from(k))
                    .is_some_and(|o| o.name == need.name) =>
            {
                Rule::Name
            }
            (Some(_), None) if candidates == 1 => Rule::Only,
            (Some(_), None) => Rule::Relations,
        };
        choices
            .push(Choice {
                frame: need.frame,
                object,
                rule,
                candidates: u16::try_from(candidates).unwrap_or(u16::MAX),
            })
            .map_err(|_| full)?;
    }
    Ok(Match {
        choices,
        cost,
        exhaustive,
    })
}

struct Search<'a, const M: usize> {
    needs: &'a [ObjectNeed],
    scene: &'a [SceneObject],
    latched: &'a [Option<SceneObject>],
    excluded: &'a dyn Fn(usize) -> bool,
    /// Per frame: [`Search::by_name`], computed once.
    by_name: Vec<bool, M>,
    current: Vec<Option<u16>, M>,
    best: Vec<Option<u16>, M>,
    /// (frames matched, cost) of `best`.
    best_key: Option<(usize, f32)>,
    nodes: u32,
    budget: u32,
}

impl<const M: usize> Search<'_, M> {
    /// Whether frame `i` prefers objects with its name: one is usable, or the name
    /// is required. O(k).
    fn by_name(&self, need: &ObjectNeed) -> bool {
        need.name_required
            || self
                .scene
                .iter()
                .enumerate()
                .any(|(k, o)| self.usable(need, k, o) && o.name == need.name)
    }

    fn usable(&self, need: &ObjectNeed, k: usize, o: &SceneObject) -> bool {
        o.kind == need.kind && !(self.excluded)(k)
    }

    /// Whether frame `i` may take scene object `k`, ignoring the other frames'
    /// choices. O(1).
    fn takes(&self, i: usize, k: usize) -> bool {
        let (Some(need), Some(o)) = (self.needs.get(i), self.scene.get(k)) else {
            return false;
        };
        match self.latched.get(i).and_then(Option::as_ref) {
            Some(l) => o.kind == l.kind && o.name == l.name,
            None => {
                let by_name = self.by_name.get(i).copied().unwrap_or(false);
                self.usable(need, k, o) && (!by_name || o.name == need.name)
            }
        }
    }

    /// Where frame `i` is under the current assignment: latched pose first.
    fn position(&self, i: usize) -> Option<[f32; 3]> {
        if let Some(l) = self.latched.get(i).and_then(Option::as_ref) {
            return Some(l.pose.position);
        }
        let k = self.current.get(i).copied().flatten()?;
        self.scene.get(usize::from(k)).map(|o| o.pose.position)
    }

    /// Relation cost added by frame `i` against the frames before it.
    fn added_cost(&self, i: usize) -> f32 {
        let (Some(p), Some(need)) = (self.position(i), self.needs.get(i)) else {
            return 0.0;
        };
        let mut cost = 0.0;
        for (j, other) in self.needs.iter().enumerate().take(i) {
            if let Some(q) = self.position(j) {
                cost += (distance(p, q) - distance(need.position, other.position)).abs();
            }
        }
        cost
    }

    fn visit(&mut self, i: usize, matched: usize, cost: f32) -> Result<(), Error> {
        self.nodes = self.nodes.saturating_add(1);
        let remaining = self.needs.len().saturating_sub(i);
        if let Some((best_matched, best_cost)) = self.best_key {
            let out_of_budget = self.nodes > self.budget;
            let cannot_win = matched + remaining < best_matched
                || (matched + remaining == best_matched && cost >= best_cost);
            if out_of_budget || cannot_win {
                return Ok(());
            }
        }
        if i >= self.needs.len() {
            let better = self
                .best_key
                .is_none_or(|(m, c)| matched > m || (matched == m && cost < c));
            if better {
                self.best.clone_from(&self.current);
                self.best_key = Some((matched, cost));
            }
            return Ok(());
        }
        let full = Error::TooManyFrames { capacity: M };
        let mut any = false;
        for k in 0..self.scene.len() {
            let Ok(index) = u16::try_from(k) else {
                break;
            };
            if !self.takes(i, k) || self.current.contains(&Some(index)) {
                continue;
            }
            any = true;
            self.current.push(Some(index)).map_err(|_| full)?;
            let added = self.added_cost(i);
            self.visit(i.saturating_add(1), matched.saturating_add(1), cost + added)?;
            self.current.pop();
        }
        if !any {
            self.current.push(None).map_err(|_| full)?;
            self.visit(i.saturating_add(1), matched, cost)?;
            self.current.pop();
        }
        Ok(())
    }
}

fn distance(a: [f32; 3], b: [f32; 3]) -> f32 {
    let [x, y, z] = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    math::sqrt(x * x + y * y + z * z)
}
