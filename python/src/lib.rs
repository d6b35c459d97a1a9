//! The Python module `teachonce`: learn a program from a demonstration given as
//! numpy arrays, adapt it to new object poses, save and load the CLI's program
//! files. Every step is the host library's: the arrays become the text of the
//! CLI's demonstration CSV and scene JSON, parsed and checked by the same code,
//! and `learn` and `adapt` run as the commands do, so results and error messages
//! are the CLI's. Keyword options are the commands' options (`d_max=0.1` is
//! `--d-max 0.1`), parsed by clap as the CLI parses them.
#![deny(unsafe_code)]

use std::ffi::CString;
use std::path::{Path, PathBuf};

use clap::Parser;
use numpy::ndarray::ArrayView2;
use numpy::{AllowTypeChange, PyArray1, PyArray2, PyArrayLike1, PyArrayLike2, PyArrayMethods};
use pyo3::exceptions::{PyUserWarning, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList, PyTuple};

use teachonce::atomic::write_atomic;
use teachonce::cmd::adapt::reproduce;
use teachonce::cmd::inspect::segments_json;
use teachonce::cmd::timing::TimingArgs;
use teachonce::cmd::{strict_refusal, Model, ObjectsArgs, Thresholds};
use teachonce::error::{write_error, CliError};
use teachonce::format::demo_csv::{format_demo, parse_demo, Demo, DemoRow, QuaternionOrder};
use teachonce::format::program_file::{load_behavior, HostProgram, HostResources};
use teachonce::format::scene::parse_scene;
use teachonce::pipeline::{learn_parsed, new_scene, out_rows, AdaptOptions, LearnOptions};
use teachonce::plausibility::Warning;

pyo3::create_exception!(
    teachonce,
    Error,
    PyValueError,
    "What `teachonce` refused, with the CLI's message: what, where and the fix."
);
pyo3::create_exception!(
    teachonce,
    PlausibilityWarning,
    PyUserWarning,
    "An input that parses but is probably wrong (the CLI's warnings); an Error with strict=True."
);

/// Stands for the demonstration CSV in messages: its line L is row L - 2 of the
/// arrays (line 1 is the header).
const DEMO_NAME: &str = "<demonstration>";
/// Stands for the scene JSON (`{"start": ..., "objects": [...]}`) in messages.
const SCENE_NAME: &str = "<scene>";

fn error(e: CliError) -> PyErr {
    Error::new_err(e.0)
}

fn error_of(e: impl std::fmt::Display) -> PyErr {
    Error::new_err(e.to_string())
}

/// `learn`'s options as keyword arguments.
#[derive(Parser)]
#[command(
    name = "teachonce.learn",
    no_binary_name = true,
    disable_help_flag = true
)]
struct LearnKwargs {
    #[command(flatten)]
    thresholds: Thresholds,
    /// `learn --strict`.
    #[arg(long)]
    strict: bool,
    /// `learn --require-name`.
    #[arg(long)]
    require_name: Vec<String>,
}

/// `adapt`'s options as keyword arguments (the rate is an argument of its own).
#[derive(Parser)]
#[command(
    name = "Program.adapt",
    no_binary_name = true,
    disable_help_flag = true
)]
struct AdaptKwargs {
    #[command(flatten)]
    model: Model,
    #[command(flatten)]
    objects: ObjectsArgs,
    #[command(flatten)]
    timing: TimingArgs,
    /// `adapt --strict`.
    #[arg(long)]
    strict: bool,
}

/// Keyword arguments as command-line options: `name_x=v` is `--name-x=v`, `True`
/// a flag, `False` and `None` nothing, a list or tuple the option repeated.
fn options_argv(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<String>> {
    let mut argv = Vec::new();
    for (key, value) in kwargs.into_iter().flat_map(PyDictMethods::iter) {
        let flag = format!("--{}", key.extract::<String>()?.replace('_', "-"));
        if value.is_none() {
            continue;
        }
        if value.is_instance_of::<PyBool>() {
            if value.is_truthy()? {
                argv.push(flag);
            }
        } else if value.is_instance_of::<PyList>() || value.is_instance_of::<PyTuple>() {
            for item in value.try_iter()? {
                argv.push(format!("{flag}={}", item?.str()?));
            }
        } else {
            argv.push(format!("{flag}={}", value.str()?));
        }
    }
    Ok(argv)
}

/// Parses keyword arguments as the CLI parses its options; clap's message, without
/// its usage lines, on error.
fn parse_options<T: Parser>(function: &str, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<T> {
    T::try_parse_from(options_argv(kwargs)?).map_err(|e| {
        let text = e.to_string();
        let said: Vec<&str> = text
            .lines()
            .map(str::trim)
            .take_while(|l| !l.starts_with("Usage:"))
            .filter(|l| !l.is_empty())
            .collect();
        Error::new_err(format!(
            "{function}: {} (keyword arguments are the CLI's options: name_x=value is --name-x value)",
            said.join(" ").trim_start_matches("error: ")
        ))
    })
}

/// The demonstration as the CSV text `teachonce learn` reads
/// ([`format_demo`]: every number with all its digits, so parsing it gives the
/// arrays' values exactly).
fn demo_csv(t: &[f64], pq: ArrayView2<'_, f64>, gripper: Option<&[f64]>) -> PyResult<String> {
    if pq.ncols() != 7 || pq.nrows() != t.len() {
        return Err(Error::new_err(format!(
            "pq: shape ({}, {}), expected ({}, 7) for {} times: rows of x, y, z, qw, qx, qy, qz (pytransform3d's pq)",
            pq.nrows(),
            pq.ncols(),
            t.len(),
            t.len()
        )));
    }
    if let Some(g) = gripper.filter(|g| g.len() != t.len()) {
        return Err(Error::new_err(format!(
            "gripper: {} values, expected one per time ({})",
            g.len(),
            t.len()
        )));
    }
    let rows = t
        .iter()
        .zip(pq.rows())
        .enumerate()
        .map(|(i, (&t, row))| DemoRow {
            line: i + 2,
            t,
            position: [row[0], row[1], row[2]],
            orientation_wxyz: [row[3], row[4], row[5], row[6]],
            gripper: gripper.and_then(|g| g.get(i).copied()),
        })
        .collect();
    Ok(format_demo(&Demo {
        rows,
        has_gripper: gripper.is_some(),
        quaternion_columns: QuaternionOrder::Wxyz,
    }))
}

/// The scene JSON text of `start_pq` (optional) and `objects` (the scene file's
/// object dicts; numpy arrays and scalars become lists and numbers).
fn scene_json(
    py: Python<'_>,
    start_pq: Option<&[f64]>,
    objects: &Bound<'_, PyAny>,
) -> PyResult<String> {
    let scene = PyDict::new(py);
    if let Some(pq) = start_pq {
        let (7, Some(position), Some(orientation)) = (pq.len(), pq.get(..3), pq.get(3..)) else {
            return Err(Error::new_err(format!(
                "start_pq: {} values, expected 7: x, y, z, qw, qx, qy, qz (pytransform3d's pq)",
                pq.len()
            )));
        };
        let start = PyDict::new(py);
        start.set_item("position", position)?;
        start.set_item("orientation_wxyz", orientation)?;
        scene.set_item("start", start)?;
    }
    scene.set_item("objects", objects)?;
    let to_list = py
        .import("operator")?
        .getattr("methodcaller")?
        .call1(("tolist",))?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("default", to_list)?;
    py.import("json")?
        .call_method("dumps", (scene,), Some(&kwargs))
        .and_then(|text| text.extract::<String>())
        .map_err(|e| {
            Error::new_err(format!(
                "{SCENE_NAME}: objects: not expressible as scene JSON ({e}); fix: give each object as a dict of str, float and lists or numpy arrays of floats"
            ))
        })
}

/// The CLI's warnings as Python warnings, or under `strict` the CLI's refusal.
fn warn(py: Python<'_>, warnings: &[Warning], strict: bool) -> PyResult<()> {
    if let Some(refusal) = strict_refusal(warnings).filter(|_| strict) {
        return Err(error(refusal));
    }
    let category = py.get_type::<PlausibilityWarning>();
    for w in warnings {
        PyErr::warn(py, category.as_any(), &CString::new(w.to_string())?, 2)?;
    }
    Ok(())
}

/// A JSON value of the host library as Python objects.
fn python_of(py: Python<'_>, value: &serde_json::Value) -> PyResult<Py<PyAny>> {
    Ok(py
        .import("json")?
        .call_method1("loads", (value.to_string(),))?
        .unbind())
}

/// Learns a program from one demonstration and its scene, as `teachonce learn`.
///
/// t: (n,) seconds, strictly increasing. pq: (n, 7) rows of x, y, z, qw, qx, qy, qz
/// (pytransform3d's pq), metres. objects: the scene file's object dicts (`name`,
/// `kind`, `position`, `orientation_wxyz`, `radius`, optional `d_max`, `d_blend`).
/// gripper: (n,) opening, optional. start_pq: the scene's `start` pose, optional
/// (checked against the demonstration's first pose). Keyword options are `learn`'s:
/// d_max, d_blend, core_scale, no_condition, condition_tolerance_mm,
/// condition_tolerance_rad, require_name (a list), strict. Raises teachonce.Error
/// with the CLI's message; the CLI's warnings are PlausibilityWarning.
#[pyfunction]
#[pyo3(signature = (t, pq, objects, gripper=None, start_pq=None, **options))]
fn learn<'py>(
    py: Python<'py>,
    t: PyArrayLike1<'py, f64, AllowTypeChange>,
    pq: PyArrayLike2<'py, f64, AllowTypeChange>,
    objects: &Bound<'py, PyAny>,
    gripper: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
    start_pq: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Program> {
    let kwargs: LearnKwargs = parse_options("teachonce.learn", options)?;
    let t = t.as_array().to_vec();
    let gripper = gripper.map(|g| g.as_array().to_vec());
    let text = demo_csv(&t, pq.as_array(), gripper.as_deref())?;
    let demo = parse_demo(DEMO_NAME, &text).map_err(error_of)?;
    let start = start_pq.map(|s| s.as_array().to_vec());
    let scene =
        parse_scene(SCENE_NAME, &scene_json(py, start.as_deref(), objects)?).map_err(error_of)?;
    let options = LearnOptions {
        require_name: kwargs.require_name,
        ..kwargs.thresholds.options()
    };
    let learned = learn_parsed(
        &demo,
        Path::new(DEMO_NAME),
        &scene,
        Path::new(SCENE_NAME),
        &options,
    )
    .map_err(error)?;
    warn(py, &learned.warnings, kwargs.strict)?;
    Ok(Program {
        program: learned.program,
        resources: learned.resources,
        bytes: learned.bytes,
    })
}

/// A learned program: the content of a program file of `teachonce learn`.
#[pyclass(module = "teachonce", frozen)]
struct Program {
    program: Box<HostProgram>,
    resources: HostResources,
    /// The program file's bytes.
    bytes: Vec<u8>,
}

#[pymethods]
impl Program {
    /// Adapts the program to a new scene, as `teachonce adapt`.
    ///
    /// start_pq: the robot's current tool pose (x, y, z, qw, qx, qy, qz), or None
    /// for the demonstration's start. objects: the new scene's object dicts.
    /// rate: output rate in Hz (None: one row per demonstrated sample). Keyword
    /// options are `adapt`'s: transfer, blend, window, start, paper, strict_objects,
    /// no_time_scaling, max_speed, max_acceleration, max_angular_speed,
    /// max_angular_acceleration, control_rate, strict.
    #[pyo3(signature = (start_pq, objects, rate=None, **options))]
    fn adapt<'py>(
        &self,
        py: Python<'py>,
        start_pq: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
        objects: &Bound<'py, PyAny>,
        rate: Option<f64>,
        options: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Trajectory> {
        let kwargs: AdaptKwargs = parse_options("Program.adapt", options)?;
        let options = AdaptOptions {
            config: kwargs.model.config(),
            rate,
            strict_objects: kwargs.objects.strict_objects,
            scaling: kwargs.timing.scaling(),
            joint_check: Default::default(),
        };
        let start = start_pq.map(|s| s.as_array().to_vec());
        let file = parse_scene(SCENE_NAME, &scene_json(py, start.as_deref(), objects)?)
            .map_err(error_of)?;
        let (scene, notes) = new_scene(
            Path::new(SCENE_NAME),
            file,
            &self.program,
            &self.resources,
            options.strict_objects,
        )
        .map_err(error)?;
        let reproduction = reproduce(&self.program, &scene, &options).map_err(error)?;
        warn(py, &reproduction.warnings, kwargs.strict)?;
        let rows = out_rows(&self.program, &reproduction.rows);
        let n = rows.len();
        let column = |f: &dyn Fn(&teachonce::format::adapted_csv::OutRow) -> f64| {
            PyArray1::from_vec(py, rows.iter().map(f).collect()).unbind()
        };
        let pq: Vec<f64> = rows
            .iter()
            .flat_map(|r| r.position.iter().chain(&r.orientation_wxyz))
            .map(|&v| f64::from(v))
            .collect();
        Ok(Trajectory {
            t: column(&|r| f64::from(r.t)),
            pq: PyArray1::from_vec(py, pq).reshape([n, 7])?.unbind(),
            gripper: self
                .program
                .has_gripper()
                .then(|| column(&|r| r.gripper.map_or(f64::NAN, f64::from))),
            segment: PyArray1::from_vec(py, rows.iter().map(|r| r.segment).collect()).unbind(),
            notes,
            moved_frames: reproduction.report.moved_frames,
            squashed_transfers: reproduction.report.squashed_transfers,
            limited_windows: reproduction.report.limited_windows,
        })
    }

    /// Writes the program file (`teachonce adapt PATH` and `inspect PATH` read it).
    fn save(&self, path: PathBuf) -> PyResult<()> {
        write_atomic(&path, &self.bytes).map_err(|e| error(write_error(&path, &e)))
    }

    /// Reads a program file written by `teachonce learn` or Program.save.
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let (program, resources) = load_behavior(&path).map_err(error)?;
        let bytes = std::fs::read(&path).map_err(|e| {
            Error::new_err(format!(
                "{}: cannot read: {e}; fix: check the path and the permissions",
                path.display()
            ))
        })?;
        Ok(Program {
            program,
            resources,
            bytes,
        })
    }

    /// The segments as `teachonce inspect --json` lists them: index, kind
    /// (`object` or `transfer`), from_frame, to_frame, first_sample, last_sample,
    /// blend_samples.
    #[getter]
    fn segments(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        python_of(py, &segments_json(&self.program))
    }

    /// Whether the demonstration had a gripper column.
    #[getter]
    fn has_gripper(&self) -> bool {
        self.program.has_gripper()
    }

    /// The demonstration's duration, s.
    #[getter]
    fn duration(&self) -> f32 {
        self.program.duration()
    }

    fn __repr__(&self) -> String {
        format!(
            "<teachonce.Program: {} samples, {} frames, {} segments>",
            self.program.samples().len(),
            self.program.frames().len(),
            self.program.segments().len()
        )
    }
}

/// An adapted trajectory, the columns of `teachonce adapt`'s CSV: t (n,), pq
/// (n, 7) rows of x, y, z, qw, qx, qy, qz, gripper (n,) or None without a gripper,
/// segment (n,); notes: the CLI's notes on the scene (objects ignored, choices);
/// moved_frames, squashed_transfers, limited_windows: what `adapt` reports.
#[pyclass(module = "teachonce", frozen, get_all)]
struct Trajectory {
    t: Py<PyArray1<f64>>,
    pq: Py<PyArray2<f64>>,
    gripper: Option<Py<PyArray1<f64>>>,
    segment: Py<PyArray1<u32>>,
    notes: Vec<String>,
    moved_frames: u16,
    squashed_transfers: u16,
    limited_windows: u16,
}

/// teachonce: one-shot robot programming by demonstration.
#[pymodule]
#[pyo3(name = "teachonce")]
fn teachonce_py(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(learn, m)?)?;
    m.add_class::<Program>()?;
    m.add_class::<Trajectory>()?;
    m.add("Error", m.py().get_type::<Error>())?;
    m.add(
        "PlausibilityWarning",
        m.py().get_type::<PlausibilityWarning>(),
    )?;
    Ok(())
}
