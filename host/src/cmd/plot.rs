//! `teachonce plot`: demonstration and reproductions in a top and a side view and
//! their speeds against time; one colour per trajectory, the segment class (object /
//! transfer / blend, as in the paper's Fig. 1) as the line style; frames, object
//! radii and hulls drawn.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use teachonce_core::{
    transfer_frame, AdaptConfig, BlendShape, Frame, Mapping, MotionMeter, Pose, SegmentKind,
    Speeds, TransferModel, NO_FRAME,
};

use super::timing::TimingArgs;
use super::{Model, ObjectsArgs};
use crate::convert::demo_samples;
use crate::error::{write_error, CliError, CliResult};
use crate::format::demo_csv::read_demo;
use crate::format::program_file::{load_behavior, HostProgram, HostResources};
use crate::pipeline::{adapt_to, explain_scaling, read_new_scene, setpoints, Scaling};
use crate::svg::{FrameGlyph, LineStyle, Plot, SegmentClass, Series};

/// Arguments of `teachonce plot`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Program file.
    pub program: PathBuf,
    /// New scenes to reproduce in (repeatable).
    #[arg(long)]
    pub scene: Vec<PathBuf>,
    /// SVG file to write.
    #[arg(short, long)]
    pub output: PathBuf,
    /// One row of views per scene (the demonstration, that scene's reproduction,
    /// its reference and frames), all at one scale, instead of all in one.
    #[arg(long)]
    pub panels: bool,
    /// A reference trajectory (demonstration or adapted CSV) drawn under the
    /// reproduction of the scene given in the same place: the first --reference
    /// goes with the first --scene, and so on (e.g. the human demonstration of
    /// that scene). Repeatable.
    #[arg(long, value_name = "CSV")]
    pub reference: Vec<PathBuf>,
    /// The transfer model and the blend.
    #[command(flatten)]
    pub model: Model,
    /// How the scene's objects are matched to the program's frames.
    #[command(flatten)]
    pub objects: ObjectsArgs,
    /// How the reproductions are timed (the speed panels), as in `adapt`.
    #[command(flatten)]
    pub timing: TimingArgs,
}

/// `teachonce plot`.
pub fn run(args: &Args) -> CliResult<()> {
    let mut inputs: Vec<&Path> = vec![&args.program];
    inputs.extend(args.scene.iter().map(PathBuf::as_path));
    inputs.extend(args.reference.iter().map(PathBuf::as_path));
    crate::atomic::check_output(&args.output, &inputs).map_err(|e| CliError(e.to_string()))?;
    if args.reference.len() > args.scene.len() {
        return Err(CliError(format!(
            "{} references for {} scenes; fix: give each --reference after the --scene it belongs to, at most one per scene",
            args.reference.len(),
            args.scene.len()
        )));
    }
    plot(
        &args.program,
        &args.scene,
        &args.output,
        &PlotOptions {
            config: args.model.config(),
            scaling: args.timing.scaling(),
            strict_objects: args.objects.strict_objects,
            references: args.reference.clone(),
            panels: args.panels,
        },
    )
}

fn rotation_columns(pose: &Pose) -> [[f64; 3]; 3] {
    let r = pose
        .try_rotation()
        .map(nalgebra::UnitQuaternion::to_rotation_matrix)
        .unwrap_or_default();
    let m = r.matrix();
    [0, 1, 2].map(|c| [0, 1, 2].map(|row| f64::from(m[(row, c)])))
}

/// A demonstrated frame with its hull, or (`moved`) a frame of a new scene, labelled
/// `f_i'` and without hull so that the picture stays readable.
fn frame_glyph(f: &Frame, index: usize, style: LineStyle, moved: bool) -> FrameGlyph {
    FrameGlyph {
        label: if moved {
            format!("f{index}'")
        } else {
            format!("f{index} {}", f.name)
        },
        origin: f.pose.position.map(f64::from),
        rotation: rotation_columns(&f.pose),
        object_radius: (f.radius > 0.0).then_some(f64::from(f.radius)),
        d_max: (!moved && f.d_max > 0.0).then_some(f64::from(f.d_max)),
        style,
    }
}

/// The demonstration's transfer frames, drawn as in Fig. 1.
fn transfer_glyphs(program: &HostProgram) -> Vec<FrameGlyph> {
    let frames = program.frames();
    let up = Vector3::from(program.up());
    program
        .segments()
        .iter()
        .enumerate()
        .filter_map(|(k, s)| {
            let SegmentKind::Transfer { from, to } = s.kind else {
                return None;
            };
            let (p, q) = (frames.get(usize::from(from))?, frames.get(usize::from(to))?);
            let v = transfer_frame(
                &p.pose.point(),
                p.d_max,
                &q.pose.point(),
                q.d_max,
                &up,
                &p.pose.try_rotation().ok()?,
            )?;
            let pose = Pose::from_parts(&Point3::from(v.origin.coords), &v.rotation);
            Some(FrameGlyph {
                label: format!("V{k}"),
                origin: pose.position.map(f64::from),
                rotation: rotation_columns(&pose),
                object_radius: None,
                d_max: None,
                style: LineStyle::Demonstration,
            })
        })
        .collect()
}

fn class_of(mapping: Mapping) -> SegmentClass {
    match mapping {
        Mapping::Object => SegmentClass::Object,
        Mapping::Transfer => SegmentClass::Transfer,
        Mapping::Blend => SegmentClass::Blend,
    }
}

/// The class of each sample of the demonstration as `config` would treat it
/// (blend bands only where the config blends).
fn demo_classes(program: &HostProgram, config: &AdaptConfig) -> Vec<SegmentClass> {
    program
        .samples()
        .iter()
        .map(|s| {
            match program
                .segments()
                .get(usize::from(s.segment))
                .map(|g| g.kind)
            {
                Some(SegmentKind::Transfer { .. })
                    if s.blend_frame != NO_FRAME
                        && config.blend != BlendShape::Off
                        && config.transfer == TransferModel::Stretch =>
                {
                    SegmentClass::Blend
                }
                Some(SegmentKind::Transfer { .. }) => SegmentClass::Transfer,
                _ => SegmentClass::Object,
            }
        })
        .collect()
}

/// The speeds between consecutive poses, for the speed panels.
fn speeds<'a>(poses: impl Iterator<Item = (f32, &'a Pose)>) -> Vec<Speeds> {
    let mut meter = MotionMeter::new();
    poses.filter_map(|(t, pose)| meter.push(t, pose)).collect()
}

/// How `plot` draws.
#[derive(Debug, Clone, Default)]
pub struct PlotOptions {
    /// The reproduction model.
    pub config: AdaptConfig,
    /// How the reproductions are timed (`None`: the demonstrated timing).
    pub scaling: Option<Scaling>,
    /// Refuse scene objects of kinds the program does not use.
    pub strict_objects: bool,
    /// A reference trajectory CSV for each of the first scenes, in order.
    pub references: Vec<PathBuf>,
    /// One row of views per scene.
    pub panels: bool,
}

/// A reference trajectory as the series of scene `index`, labelled `scene`.
fn reference_series(path: &Path, index: usize, scene: &str) -> CliResult<Series> {
    let demo = read_demo(path).map_err(CliError::from_display)?;
    let samples = demo_samples(&demo);
    Ok(Series {
        label: scene.to_string(),
        points: demo.rows.iter().map(|r| r.position).collect(),
        classes: Vec::new(),
        speeds: speeds(samples.iter().map(|s| (s.t, &s.pose))),
        style: LineStyle::Reference(index),
    })
}

/// Builds the plot of `program` and its reproductions in `scenes`, with the
/// references of `options`.
pub fn build_plot(
    program_path: &Path,
    program: &HostProgram,
    resources: &HostResources,
    scenes: &[PathBuf],
    options: &PlotOptions,
) -> CliResult<Plot> {
    let (config, scaling) = (&options.config, options.scaling.as_ref());
    let mut series = vec![Series {
        label: "demonstration".to_string(),
        points: program
            .samples()
            .iter()
            .map(|s| s.sample.pose.position.map(f64::from))
            .collect(),
        classes: demo_classes(program, config),
        speeds: speeds(
            program
                .samples()
                .iter()
                .map(|s| (s.sample.t, &s.sample.pose)),
        ),
        style: LineStyle::Demonstration,
    }];
    let mut frames: Vec<FrameGlyph> = program
        .frames()
        .iter()
        .enumerate()
        .map(|(i, f)| frame_glyph(f, i, LineStyle::Demonstration, false))
        .collect();
    frames.extend(transfer_glyphs(program));
    for (index, path) in scenes.iter().enumerate() {
        let scene = read_new_scene(path, program, resources, options.strict_objects)?;
        let adapted = adapt_to(program, &scene, config)?;
        // One row per demonstrated sample (the classes are per sample), timed as
        // `adapt` times them.
        let rows = setpoints(&adapted, None, scaling)
            .map_err(|e| explain_scaling(e, program, &scene, scaling))?;
        let points = rows
            .iter()
            .map(|s| s.pose.position.map(f64::from))
            .collect();
        let label = path.file_stem().map_or_else(
            || path.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        let classes = (0..adapted.len())
            .map(|j| adapted.mapping(j).map_or(SegmentClass::Object, class_of))
            .collect();
        if let Some(reference) = options.references.get(index) {
            series.push(reference_series(reference, index, &label)?);
        }
        series.push(Series {
            label,
            points,
            classes,
            speeds: speeds(rows.iter().map(|r| (r.t, &r.pose))),
            style: LineStyle::Reproduction(index),
        });
        // The new frames: f_0 is the new start, objects as matched (named by frame).
        for (i, f) in program.frames().iter().enumerate() {
            let pose = if i == 0 {
                Some(scene.start)
            } else {
                scene
                    .objects
                    .iter()
                    .find(|o| o.name == f.name)
                    .map(|o| o.pose)
            };
            if let Some(pose) = pose {
                if !pose.bits_eq(&f.pose) {
                    let moved = Frame { pose, ..f.clone() };
                    frames.push(frame_glyph(&moved, i, LineStyle::Reproduction(index), true));
                }
            }
        }
    }
    Ok(Plot {
        title: format!(
            "{}: the demonstration (black) and its reproductions",
            program_path.display()
        ),
        series,
        frames,
    })
}

/// Plots the program in `program_path` and its reproductions in `scenes` to `out`.
pub fn plot(
    program_path: &Path,
    scenes: &[PathBuf],
    out: &Path,
    options: &PlotOptions,
) -> CliResult<()> {
    let (program, resources) = load_behavior(program_path)?;
    let plot = build_plot(program_path, &program, &resources, scenes, options)?;
    let write = if options.panels {
        crate::svg::write_svg_panels
    } else {
        crate::svg::write_svg
    };
    write(out, &plot).map_err(|e| write_error(out, &e))?;
    println!(
        "wrote {}: top and side view{} and speeds against time, {} trajectories, one colour per scene{}; solid = rigid with an object, dashed = transfer, dotted = mapped by two frames or blended",
        out.display(),
        if options.panels { " per scene" } else { "" },
        plot.series.len(),
        if options.references.is_empty() { "" } else { ", references wide and translucent" }
    );
    Ok(())
}
