//! `teachonce run --behaviors`: the device's executive runs named behaviors over a
//! timeline of scenes (or, with `--dry-run`, the host computes the same run).

use std::path::Path;

use teachonce_core::behavior::Event;
use teachonce_core::wire::{state_text, Limits, RunState};
use teachonce_core::{Name, Pose};

use super::run::{missing_rows, read_scenes, telemetry_every, Args};
use crate::atomic::write_atomic;
use crate::behaviors::{
    compute_behaviors_run, unfinished, BehaviorRequest, ExecutedRow, PushedBehavior, RunSettings,
};
use crate::client::{connect, execute_behaviors, BehaviorsPlan};
use crate::error::{write_error, CliError, CliResult};
use crate::format::adapted_csv::{format_trajectory, OutRow};
use crate::format::program_file::load_program;
use crate::format::program_file::HostProgram;

/// `NAME` or `NAME@SECONDS` of --behaviors.
fn parse_request(text: &str) -> CliResult<(Name, f32)> {
    let (name, at) = match text.split_once('@') {
        Some((name, at)) => {
            let at: f32 = at.parse().map_err(|_| {
                CliError(format!(
                    "--behaviors `{text}`: `{at}` is not a time in seconds; fix: e.g. {name}@2.5"
                ))
            })?;
            if !(at.is_finite() && at >= 0.0) {
                return Err(CliError(format!(
                    "--behaviors `{text}`: the time must be 0 or more seconds"
                )));
            }
            (name, at)
        }
        None => (text, 0.0),
    };
    let name = Name::try_from(name).map_err(|_| {
        CliError(format!(
            "--behaviors `{text}`: a behavior's name has 1 to 15 bytes"
        ))
    })?;
    Ok((name, at))
}

/// `NAME[:PRIORITY]=PROGRAM.json` of --program.
fn parse_program(text: &str) -> CliResult<(Name, u8, Box<HostProgram>)> {
    let bad = || {
        CliError(format!(
            "--program `{text}`: not NAME[:PRIORITY]=PROGRAM.json; fix: e.g. --program stir:1=stir.json"
        ))
    };
    let (label, path) = text.split_once('=').ok_or_else(bad)?;
    let (name, priority) = match label.split_once(':') {
        Some((name, p)) => (name, p.parse::<u8>().map_err(|_| bad())?),
        None => (label, 0),
    };
    let name = Name::try_from(name).map_err(|_| bad())?;
    Ok((name, priority, load_program(Path::new(path))?))
}

/// The rows as `adapt`'s CSV with a `behavior` column.
fn exec_csv(rows: &[ExecutedRow], has_gripper: bool) -> String {
    let table: Vec<OutRow> = rows
        .iter()
        .map(|r| OutRow {
            t: r.setpoint.t,
            position: r.setpoint.pose.position,
            orientation_wxyz: r.setpoint.pose.orientation,
            gripper: has_gripper.then_some(r.setpoint.gripper),
            segment: u32::from(r.setpoint.segment),
        })
        .collect();
    let text = format_trajectory(&table);
    let mut out = String::with_capacity(text.len() + rows.len() * 8);
    let mut lines = text.lines();
    if let Some(header) = lines.next() {
        out.push_str(header);
        out.push_str(",behavior\n");
    }
    for (line, row) in lines.zip(rows) {
        out.push_str(line);
        out.push(',');
        out.push_str(&row.behavior);
        out.push('\n');
    }
    out
}

/// `teachonce run --behaviors`.
pub fn run(args: &Args) -> CliResult<()> {
    let inputs: Vec<&Path> = args
        .scene
        .iter()
        .chain(&args.timeline)
        .map(std::path::PathBuf::as_path)
        .collect();
    crate::atomic::check_output(&args.output, &inputs).map_err(|e| CliError(e.to_string()))?;
    let mut requested: Vec<(Name, f32)> = Vec::new();
    for text in &args.behaviors {
        requested.push(parse_request(text)?);
    }
    let names: Vec<Name> = requested.iter().map(|(n, _)| n.clone()).collect();
    let print = |e: &Event| println!("{e}");
    let (rows, events, has_gripper, place) = if args.dry_run {
        dry_run(args, &requested, print)?
    } else {
        on_device(args, &requested, print)?
    };
    let out = &args.output;
    write_atomic(out, exec_csv(&rows, has_gripper).as_bytes()).map_err(|e| write_error(out, &e))?;
    let waiting = unfinished(&names, &events);
    if waiting.is_empty() {
        println!(
            "ran {} on {place}: all finished; wrote {}: {} rows",
            names.join(","),
            out.display(),
            rows.len()
        );
        return Ok(());
    }
    let why: Vec<String> = waiting
        .iter()
        .map(|(name, reason)| match reason {
            Some(r) => format!("`{name}` cannot go on: {r}"),
            None => format!("`{name}` did not start"),
        })
        .collect();
    Err(CliError(format!(
        "{place}: {}; wrote the {} rows executed to {}",
        why.join("; "),
        rows.len(),
        out.display()
    )))
}

type Outcome = (Vec<ExecutedRow>, Vec<Event>, bool, String);

fn dry_run(args: &Args, requested: &[(Name, f32)], print: impl Fn(&Event)) -> CliResult<Outcome> {
    let mut loaded = Vec::new();
    for text in &args.programs {
        loaded.push(parse_program(text)?);
    }
    let behaviors: Vec<PushedBehavior<'_>> = loaded
        .iter()
        .map(|(name, priority, program)| PushedBehavior {
            name: name.clone(),
            priority: *priority,
            program,
        })
        .collect();
    let mut requests = Vec::new();
    for (name, at) in requested {
        let behavior = behaviors
            .iter()
            .position(|b| b.name == *name)
            .ok_or_else(|| {
                CliError(format!(
                    "--behaviors {name}: no --program {name}=PROGRAM.json given"
                ))
            })?;
        requests.push(BehaviorRequest {
            behavior,
            priority: None,
            at: *at,
        });
    }
    let start = behaviors
        .first()
        .and_then(|b| b.program.frames().first())
        .map_or(Pose::IDENTITY, |f| f.pose);
    let (scene, later) = read_scenes(args, start)?;
    let mut timeline = vec![(0.0, scene)];
    timeline.extend(later);
    let rate = args.control_rate;
    let settings = RunSettings {
        limits: Limits::default(),
        rate_hz: rate,
        every: telemetry_every(rate, args.telemetry_rate)?,
        config: args.model.config(),
        max_ticks: rate.saturating_mul(3600),
    };
    let run =
        compute_behaviors_run(&behaviors, &requests, &timeline, &settings).map_err(CliError)?;
    run.events.iter().for_each(print);
    let gripper = behaviors.iter().any(|b| b.program.has_gripper());
    Ok((run.rows, run.events, gripper, "the host (dry run)".into()))
}

/// Why `name` is no behavior of the device that stores `stored` (slot, name), and the
/// fix: the stored name it was probably meant as (a typo: at most two letters off,
/// a swap counting one), else how to store a program under that name.
fn unknown_behavior(name: &str, stored: &[(u8, &str)]) -> String {
    let listed = if stored.is_empty() {
        "the device holds no behavior".to_string()
    } else {
        let each: Vec<String> = stored
            .iter()
            .map(|(slot, n)| format!("{n} in slot {slot}"))
            .collect();
        format!("behaviors: {}", each.join(", "))
    };
    let store = format!("teachonce push PROGRAM --slot N --name {name}");
    let closest = stored
        .iter()
        .map(|(_, n)| (strsim::damerau_levenshtein(name, n), *n))
        .filter(|(d, _)| *d <= 2)
        .min();
    match closest {
        Some((_, n)) => format!(
            "no slot holds a behavior `{name}` ({listed}); fix: did you mean `{n}`? (to keep a program as `{name}`: {store})"
        ),
        None => format!("no slot holds a behavior `{name}` ({listed}); fix: {store}"),
    }
}

fn on_device(args: &Args, requested: &[(Name, f32)], print: impl Fn(&Event)) -> CliResult<Outcome> {
    let mut session = connect(&args.link)?;
    let place = session.transport.describe();
    let mut slots = Vec::new();
    for slot in 0..session.info.slots {
        if let Some(info) = session.slot_info(slot).map_err(CliError::from_display)? {
            slots.push((slot, info));
        }
    }
    let mut requests = Vec::new();
    for (name, at) in requested {
        let (slot, _) = slots
            .iter()
            .find(|(_, i)| i.behavior.as_ref().is_some_and(|b| b.name == *name))
            .ok_or_else(|| {
                let stored: Vec<(u8, &str)> = slots
                    .iter()
                    .filter_map(|(s, i)| Some((*s, i.behavior.as_ref()?.name.as_str())))
                    .collect();
                CliError(format!("{place}: {}", unknown_behavior(name, &stored)))
            })?;
        requests.push((*slot, *at));
    }
    let name_of = |slot: u8| {
        slots
            .iter()
            .find(|(s, _)| *s == slot)
            .and_then(|(_, i)| i.behavior.as_ref())
            .map(|b| b.name.clone())
            .unwrap_or_default()
    };
    let first = requests.first().map(|(s, _)| *s);
    let start = slots
        .iter()
        .find(|(s, _)| Some(*s) == first)
        .map_or(Pose::IDENTITY, |(_, i)| i.start);
    let gripper = slots
        .iter()
        .filter(|(s, _)| requests.iter().any(|(r, _)| r == s))
        .any(|(_, i)| i.has_gripper);
    let (scene, later) = read_scenes(args, start)?;
    let every = telemetry_every(session.info.control_rate_hz, args.telemetry_rate)?;
    let duration: f32 = slots.iter().map(|(_, i)| i.duration).sum();
    let last_scene = later.last().map_or(0.0, |(t, _)| *t);
    let max_seconds = f64::from(duration + last_scene) * 3.0 + 30.0;
    let mut events = Vec::new();
    let plan = BehaviorsPlan {
        scene,
        later: &later,
        requests: &requests,
        telemetry_every: every,
        config: args.model.config(),
    };
    let report = execute_behaviors(&mut session, plan, max_seconds, |e| {
        print(&e);
        events.push(e);
    })
    .map_err(CliError::from_display)?;
    if report.missing > 0 {
        return Err(missing_rows(
            &place,
            report.missing,
            report.rows.len(),
            &report.status,
            &args.output,
        ));
    }
    let rows: Vec<ExecutedRow> = report
        .rows
        .iter()
        .map(|t| ExecutedRow {
            tick: t.tick,
            setpoint: teachonce_core::Setpoint {
                t: t.t,
                pose: t.pose,
                gripper: t.gripper,
                segment: t.segment,
            },
            behavior: name_of(t.slot),
        })
        .collect();
    let s = &report.status;
    if s.state != RunState::Done {
        let out = &args.output;
        let _ = write_atomic(out, exec_csv(&rows, gripper).as_bytes());
        return Err(CliError(format!(
            "{place}: the behaviors run {} at tick {}: {}; wrote the {} rows executed to {}",
            state_text(s.state),
            s.tick,
            s.reason
                .map_or("no reason given".to_string(), |r| r.to_string()),
            rows.len(),
            out.display()
        )));
    }
    Ok((rows, events, gripper, place))
}

#[cfg(test)]
mod tests {
    use super::unknown_behavior;

    #[test]
    fn a_misspelt_behavior_is_named_with_the_stored_one() {
        let stored = [(0, "stir"), (1, "place")];
        let e = unknown_behavior("stri", &stored);
        assert!(e.contains("did you mean `stir`?"), "{e}");
        assert!(
            e.contains("behaviors: stir in slot 0, place in slot 1"),
            "{e}"
        );
        let e = unknown_behavior("pour", &stored);
        assert!(!e.contains("did you mean"), "{e}");
        assert!(
            e.ends_with("fix: teachonce push PROGRAM --slot N --name pour"),
            "{e}"
        );
        let e = unknown_behavior("stir", &[]);
        assert!(e.contains("the device holds no behavior"), "{e}");
    }
}
