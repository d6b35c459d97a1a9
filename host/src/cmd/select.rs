//! `teachonce select`: which of several programs (behaviors) a scene allows, ranked
//! by the core's selection, with the reason for every one that cannot run.

use std::path::{Path, PathBuf};

use teachonce_core::behavior::{contradictory, rank, MatchConfig, Standing, Verdict};
use teachonce_core::SceneObject;

use crate::convert::scene_objects;
use crate::error::{CliError, CliResult};
use crate::format::program_file::{
    load_program_with_notes, HostDescriptor, MAX_FRAMES, MAX_SEGMENTS,
};
use crate::format::scene::read_scene;
use crate::pipeline::{behavior_of, ignored_note, rule_text};

/// Programs `select` ranks at once.
pub const MAX_PROGRAMS: usize = 64;

/// Arguments of `teachonce select`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scene JSON: the objects present now.
    #[arg(long)]
    pub scene: PathBuf,
    /// Program files written by `teachonce learn` (at most 64).
    #[arg(required = true, num_args = 1..)]
    pub programs: Vec<PathBuf>,
    /// Machine-readable output.
    #[arg(long)]
    pub json: bool,
}

/// A program with its behavior.
struct Candidate {
    path: PathBuf,
    behavior: HostDescriptor,
}

fn load(path: &Path) -> CliResult<Candidate> {
    let (program, notes) = load_program_with_notes(path)?;
    Ok(Candidate {
        path: path.to_path_buf(),
        behavior: behavior_of(path, &program, &notes)?,
    })
}

fn standing_text(s: Standing) -> &'static str {
    match s {
        Standing::Ready => "ready",
        Standing::Partial => "partial",
        Standing::Blocked => "blocked",
    }
}

/// Why the verdict's behavior cannot (fully) run, as one phrase.
fn reason_text(v: &Verdict<MAX_FRAMES>) -> Option<String> {
    v.blocked
        .as_ref()
        .map(|(k, reason)| format!("cannot enter s_{k}: {reason}"))
}

/// One line per object frame: the object it takes and why.
fn choice_lines(c: &Candidate, v: &Verdict<MAX_FRAMES>, scene: &[SceneObject]) -> Vec<String> {
    c.behavior
        .resources
        .objects
        .iter()
        .zip(&v.matched.choices)
        .map(|(need, choice)| {
            let object = choice
                .object
                .and_then(|k| scene.get(usize::from(k)))
                .map_or_else(|| "none".to_string(), |o| format!("`{}`", o.name));
            let required = if need.name_required {
                ", name required"
            } else {
                ""
            };
            format!(
                "f_{} `{}` (kind `{}`{required}): {object}, {}, {} candidate{}",
                need.frame,
                need.name,
                need.kind,
                rule_text(choice.rule),
                choice.candidates,
                if choice.candidates == 1 { "" } else { "s" }
            )
        })
        .collect()
}

/// `teachonce select`.
pub fn run(args: &Args) -> CliResult<()> {
    if args.programs.len() > MAX_PROGRAMS {
        return Err(CliError(format!(
            "{} programs given, at most {MAX_PROGRAMS} are ranked at once; fix: pass fewer programs",
            args.programs.len()
        )));
    }
    let candidates = args
        .programs
        .iter()
        .map(|p| load(p))
        .collect::<CliResult<Vec<_>>>()?;
    let file = read_scene(&args.scene).map_err(CliError::from_display)?;
    let scene = scene_objects(&args.scene, &file)?;
    for o in &scene {
        let used = candidates.iter().any(|c| {
            c.behavior
                .resources
                .objects
                .iter()
                .any(|n| n.kind == o.kind)
        });
        if !used {
            eprintln!(
                "teachonce: note: {}",
                ignored_note(&args.scene, o, "any of the programs")
            );
        }
    }
    let mut contradictions = Vec::new();
    for (i, a) in candidates.iter().enumerate() {
        for b in candidates.iter().skip(i + 1) {
            if contradictory(&a.behavior, &b.behavior) {
                eprintln!(
                    "teachonce: warning: contradictory demonstrations: {} and {} have the same conditions and resources; a scene cannot tell them apart",
                    a.path.display(),
                    b.path.display()
                );
                contradictions.push([a.path.display().to_string(), b.path.display().to_string()]);
            }
        }
    }
    let descriptors: Vec<HostDescriptor> = candidates.iter().map(|c| c.behavior.clone()).collect();
    let verdicts = rank::<MAX_PROGRAMS, MAX_FRAMES, MAX_SEGMENTS>(
        &descriptors,
        &scene,
        &MatchConfig::default(),
    )
    .map_err(|e| CliError(format!("{}: cannot rank: {e}", args.scene.display())))?;
    let ranked = verdicts
        .iter()
        .filter_map(|v| Some((candidates.get(v.behavior)?, v)));
    if args.json {
        let value = serde_json::json!({
            "scene": args.scene.display().to_string(),
            "ranking": ranked.enumerate().map(|(i, (c, v))| serde_json::json!({
                "rank": i + 1,
                "program": c.path.display().to_string(),
                "name": c.behavior.name.as_str(),
                "standing": standing_text(v.standing),
                "blocked_state": v.blocked.as_ref().map(|(k, _)| k),
                "reason": v.blocked.as_ref().map(|(_, r)| r.to_string()),
                "relation_cost_m": v.matched.cost,
                "choices": c.behavior.resources.objects.iter().zip(&v.matched.choices).map(|(need, ch)| serde_json::json!({
                    "frame": need.frame, "frame_name": need.name.as_str(), "kind": need.kind.as_str(),
                    "name_required": need.name_required,
                    "object": ch.object.and_then(|k| scene.get(usize::from(k))).map(|o| o.name.as_str()),
                    "object_index": ch.object, "rule": rule_text(ch.rule), "candidates": ch.candidates,
                })).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
            "contradictory": contradictions,
        });
        return super::print_json(&value);
    }
    println!(
        "{}: {} program{} ranked",
        args.scene.display(),
        verdicts.len(),
        if verdicts.len() == 1 { "" } else { "s" }
    );
    for (i, (c, v)) in ranked.enumerate() {
        let reason = reason_text(v).map_or_else(String::new, |r| format!(": {r}"));
        println!(
            "{:>3}. {}: {}{reason}",
            i + 1,
            c.path.display(),
            standing_text(v.standing)
        );
        for line in choice_lines(c, v, &scene) {
            println!("       {line}");
        }
    }
    Ok(())
}
