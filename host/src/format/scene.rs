//! Scene JSON: the start pose and the objects of a (new) scene.
//!
//! ```json
//! {
//!   "start": {"position": [0.4, 0.0, 0.3], "orientation_wxyz": [1, 0, 0, 0]},
//!   "objects": [
//!     {"name": "target", "kind": "target", "position": [0.6, 0.1, 0.05],
//!      "orientation_wxyz": [1, 0, 0, 0], "radius": 0.04,
//!      "d_max": 0.10, "d_blend": 0.15}
//!   ]
//! }
//! ```
//!
//! `start` is optional; `d_max` and `d_blend` (metres) are optional
//! per-object overrides. Unknown fields are refused so a misspelt override is
//! not silently ignored. Lengths are metres, quaternions scalar first and
//! unit within the core's [`UNIT_TOLERANCE`]; values are returned as written.

use std::fmt;
use std::path::Path;

use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use teachonce_core::UNIT_TOLERANCE;

use crate::convert::MAX_NAME_BYTES;
use crate::format::demo_csv::{
    fmt_computed, read_text, strip_bom, validate_quaternion, QuaternionProblem, TextError,
};

/// A pose in the world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseF64 {
    /// Metres.
    pub position: [f64; 3],
    /// Unit quaternion, scalar first.
    #[serde(deserialize_with = "unit_quaternion")]
    pub orientation_wxyz: [f64; 4],
}

/// One object of a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "RawObject", into = "RawObject")]
pub struct ObjectF64 {
    /// Unique within the scene, 1 to [`MAX_NAME_BYTES`] bytes.
    pub name: String,
    /// 1 to [`MAX_NAME_BYTES`] bytes.
    pub kind: String,
    /// Pose of the object's frame in the world.
    pub pose: PoseF64,
    /// Hull radius in metres, `>= 0`.
    pub radius: f64,
    /// Per-object override in metres, `> 0`.
    pub d_max: Option<f64>,
    /// Per-object override in metres, `> 0` and `>= d_max` when both are set.
    pub d_blend: Option<f64>,
}

/// A validated scene file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// The robot's start pose; `None` keeps the demonstrated one.
    #[serde(default)]
    pub start: Option<PoseF64>,
    /// The objects, at most the core's limit.
    pub objects: Vec<ObjectF64>,
}

/// What is wrong with a value that is valid JSON of the right shape: raised
/// while deserialising, so that serde_json says where, or for the checks across
/// values, found after parsing and located by letting serde_json seek the value.
/// Display is `what; fix: what to do`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneProblem {
    /// A quaternion is zero.
    #[error("quaternion is zero; fix: fill in the orientation as [w, x, y, z] (identity is [1, 0, 0, 0])")]
    ZeroQuaternion,
    /// A quaternion is not of unit norm.
    #[error("quaternion norm {} is not 1 (±{UNIT_TOLERANCE:e}); fix: normalise the quaternion and check the order is [w, x, y, z]", fmt_computed(*.norm))]
    NonUnitQuaternion {
        /// The norm found.
        norm: f64,
    },
    /// A radius is negative or not finite (one in millimetres is a plausibility
    /// warning of `learn`; the device refuses one over `MAX_OBJECT_RADIUS`).
    #[error("radius {value} is not a finite number >= 0; fix: give the hull radius in metres (0 for a point)")]
    BadRadius {
        /// The value found.
        value: f64,
    },
    /// A name or kind is empty.
    #[error("{what} is empty; fix: give every object a {what}")]
    Empty {
        /// Which value: `name`, `kind`, `d_max` or `d_blend`.
        what: &'static str,
    },
    /// A name or kind is longer than the core stores.
    #[error("{what} is {len} bytes, more than {MAX_NAME_BYTES}; fix: shorten it (the core stores names and kinds in 16-byte strings)")]
    TooLong {
        /// Which value: `name`, `kind`, `d_max` or `d_blend`.
        what: &'static str,
        /// Its length, bytes.
        len: usize,
    },
    /// Two objects share a name.
    #[error("objects[{index}].name: object name `{name}` is already used by objects[{first}]; fix: give every object a unique name")]
    DuplicateName {
        /// The name.
        name: String,
        /// Index of the second object with the name.
        index: usize,
        /// Index of the first object with the name.
        first: usize,
    },
    /// A distance threshold is not positive.
    #[error("{what} {value} is not a positive number; fix: give {what} in metres, > 0, or leave it out to use the default")]
    NotPositive {
        /// Which value: `name`, `kind`, `d_max` or `d_blend`.
        what: &'static str,
        /// The value found.
        value: f64,
    },
    /// An object's `d_blend` is smaller than its `d_max`.
    #[error("objects[{index}].d_blend: d_blend {d_blend} is smaller than d_max {d_max}; fix: make d_blend at least d_max (the blend band lies outside the object region)")]
    BlendBelowMax {
        /// Index of the object in `objects`.
        index: usize,
        /// The object's `d_blend`, metres.
        d_blend: f64,
        /// The object's `d_max`, metres.
        d_max: f64,
    },
}

/// A problem with a scene file. Display is one line,
/// `FILE:LINE:COLUMN: [path: ]what is wrong; fix: what to do`.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {cause}; fix: check the path and the permissions")]
    Unreadable {
        /// The file's path, as given.
        file: String,
        /// The error of the read.
        cause: std::io::Error,
    },
    /// The file is larger than any scene ([`MAX_SCENE_FILE_BYTES`]).
    #[error("{file}: at least {len} bytes, more than any scene ({MAX_SCENE_FILE_BYTES} bytes); fix: give a scene JSON file (a start and its objects)")]
    TooLarge {
        /// The file's path, as given.
        file: String,
        /// Its size in bytes (at least).
        len: u64,
    },
    /// The file is not UTF-8.
    #[error("{file}:{line}:{column}: text is not valid UTF-8; fix: save the file as UTF-8")]
    NotUtf8 {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// 1-based byte column of the first invalid byte.
        column: usize,
    },
    /// A syntax, shape or value error, where serde_json found it; `path` is like
    /// `objects[1].orientation_wxyz` (empty at the top level).
    #[error("{file}:{line}:{column}: {}{message}; fix: {fix}", path_prefix(.path))]
    Json {
        /// The file's path, as given.
        file: String,
        /// 1-based line where serde_json found it.
        line: usize,
        /// 1-based column where serde_json found it.
        column: usize,
        /// Where in the document (empty at the top level).
        path: String,
        /// What is wrong.
        message: String,
        /// What to do.
        fix: String,
    },
}

fn path_prefix(path: &str) -> String {
    if path.is_empty() || path == "." {
        String::new()
    } else {
        format!("{path}: ")
    }
}

// The on-disk shape of an object: flat, while [`ObjectF64`] groups the pose
// (`#[serde(flatten)]` would do it, but not together with `deny_unknown_fields`).
#[derive(Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObject {
    #[serde(deserialize_with = "object_name")]
    name: String,
    #[serde(deserialize_with = "object_kind")]
    kind: String,
    position: [f64; 3],
    #[serde(deserialize_with = "unit_quaternion")]
    orientation_wxyz: [f64; 4],
    #[serde(deserialize_with = "radius")]
    radius: f64,
    #[serde(
        default,
        deserialize_with = "d_max",
        skip_serializing_if = "Option::is_none"
    )]
    d_max: Option<f64>,
    #[serde(
        default,
        deserialize_with = "d_blend",
        skip_serializing_if = "Option::is_none"
    )]
    d_blend: Option<f64>,
}

impl From<RawObject> for ObjectF64 {
    fn from(o: RawObject) -> Self {
        ObjectF64 {
            name: o.name,
            kind: o.kind,
            pose: PoseF64 {
                position: o.position,
                orientation_wxyz: o.orientation_wxyz,
            },
            radius: o.radius,
            d_max: o.d_max,
            d_blend: o.d_blend,
        }
    }
}

impl From<ObjectF64> for RawObject {
    fn from(o: ObjectF64) -> Self {
        RawObject {
            name: o.name,
            kind: o.kind,
            position: o.pose.position,
            orientation_wxyz: o.pose.orientation_wxyz,
            radius: o.radius,
            d_max: o.d_max,
            d_blend: o.d_blend,
        }
    }
}

impl Serialize for SceneFile {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        // `start` is left out rather than written as null when there is none.
        #[derive(Serialize)]
        struct Out<'a> {
            #[serde(skip_serializing_if = "Option::is_none")]
            start: Option<&'a PoseF64>,
            objects: &'a [ObjectF64],
        }
        Out {
            start: self.start.as_ref(),
            objects: &self.objects,
        }
        .serialize(s)
    }
}

fn unit_quaternion<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 4], D::Error> {
    let q = <[f64; 4]>::deserialize(d)?;
    validate_quaternion(&q).map_err(|p| {
        de::Error::custom(match p {
            QuaternionProblem::Zero => SceneProblem::ZeroQuaternion,
            QuaternionProblem::NotUnit { norm } => SceneProblem::NonUnitQuaternion { norm },
        })
    })?;
    Ok(q)
}

fn name_of<'de, D: Deserializer<'de>>(d: D, what: &'static str) -> Result<String, D::Error> {
    let text = String::deserialize(d)?;
    if text.trim().is_empty() {
        return Err(de::Error::custom(SceneProblem::Empty { what }));
    }
    if text.len() > MAX_NAME_BYTES {
        let len = text.len();
        return Err(de::Error::custom(SceneProblem::TooLong { what, len }));
    }
    Ok(text)
}

fn object_name<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    name_of(d, "name")
}

fn object_kind<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    name_of(d, "kind")
}

fn radius<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    let value = f64::deserialize(d)?;
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(de::Error::custom(SceneProblem::BadRadius { value }))
    }
}

fn positive<'de, D: Deserializer<'de>>(d: D, what: &'static str) -> Result<Option<f64>, D::Error> {
    match Option::<f64>::deserialize(d)? {
        Some(value) if value <= 0.0 => {
            Err(de::Error::custom(SceneProblem::NotPositive { what, value }))
        }
        v => Ok(v),
    }
}

fn d_max<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    positive(d, "d_max")
}

fn d_blend<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    positive(d, "d_blend")
}

/// The largest scene file read (a scene holds a start and at most 16 objects: a few
/// KiB; the bound keeps `--scene /dev/zero` from filling the memory).
pub const MAX_SCENE_FILE_BYTES: u64 = 1 << 20;

/// Reads and validates a scene file; messages name `path` as given.
pub fn read_scene(path: &Path) -> Result<SceneFile, SceneError> {
    let file = path.display().to_string();
    match read_text(path, MAX_SCENE_FILE_BYTES) {
        Ok(text) => parse_scene(&file, &text),
        Err(TextError::Io(cause)) => Err(SceneError::Unreadable { file, cause }),
        Err(TextError::TooLarge { len }) => Err(SceneError::TooLarge { file, len }),
        Err(TextError::NotUtf8 { line, column }) => Err(SceneError::NotUtf8 { file, line, column }),
    }
}

/// Parses and validates scene JSON; `name` stands for the file in messages.
pub fn parse_scene(name: &str, text: &str) -> Result<SceneFile, SceneError> {
    let text = strip_bom(text);
    let mut de = serde_json::Deserializer::from_str(text);
    let scene: SceneFile = serde_path_to_error::deserialize(&mut de)
        .map_err(|e| json_error(name, &e.path().to_string(), e.inner()))?;
    de.end().map_err(|e| json_error(name, "", &e))?;
    if let Some((steps, problem)) = check_across(&scene) {
        let (line, column) = locate(text, &steps).unwrap_or((1, 1));
        let message = problem.to_string();
        let (message, fix) = message.split_once("; fix: ").unwrap_or((&message, ""));
        return Err(SceneError::Json {
            file: name.to_string(),
            line,
            column,
            path: String::new(),
            message: message.to_string(),
            fix: fix.to_string(),
        });
    }
    Ok(scene)
}

/// The checks across values: unique names, `d_blend >= d_max`.
fn check_across(scene: &SceneFile) -> Option<(Vec<Step>, SceneProblem)> {
    scene.objects.iter().enumerate().find_map(|(i, o)| {
        let at = |key| vec![Step::Key("objects"), Step::Index(i), Step::Key(key)];
        if let Some(first) = scene.objects.iter().take(i).position(|p| p.name == o.name) {
            let name = o.name.clone();
            return Some((
                at("name"),
                SceneProblem::DuplicateName {
                    name,
                    index: i,
                    first,
                },
            ));
        }
        match (o.d_max, o.d_blend) {
            (Some(d_max), Some(d_blend)) if d_blend < d_max => Some((
                at("d_blend"),
                SceneProblem::BlendBelowMax {
                    index: i,
                    d_blend,
                    d_max,
                },
            )),
            _ => None,
        }
    })
}

fn json_error(name: &str, path: &str, e: &serde_json::Error) -> SceneError {
    // serde_json appends " at line L column C"; we print the location first.
    let full = e.to_string();
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    let message = full.strip_suffix(&suffix).unwrap_or(&full);
    // The value checks above say their own fix (`SceneProblem`); serde's own
    // errors get one by category.
    let (message, fix) = match message.split_once("; fix: ") {
        Some((what, fix)) => (what.to_string(), fix.to_string()),
        None => (message.to_string(), match e.classify() {
            serde_json::error::Category::Eof => {
                "the file ends too early: close every bracket and brace, or copy the file again"
            }
            serde_json::error::Category::Syntax | serde_json::error::Category::Io => {
                "check the JSON syntax there (commas, brackets, double quotes; numbers within a 64-bit float; NaN and Infinity are not JSON)"
            }
            serde_json::error::Category::Data => {
                "the shape is {\"start\": {\"position\": [x,y,z], \"orientation_wxyz\": [w,x,y,z]}, \"objects\": [{\"name\", \"kind\", \"position\", \"orientation_wxyz\", \"radius\"[, \"d_max\", \"d_blend\"]}]} (unknown fields are refused so a misspelt setting is not ignored)"
            }
        }.to_string()),
    };
    SceneError::Json {
        file: name.to_string(),
        line: e.line().max(1),
        // serde_json says column 0 before the first character of a line.
        column: e.column().max(1),
        // Where in the shape a syntax error falls says nothing (and may be `?`).
        path: match e.classify() {
            serde_json::error::Category::Data => path.to_string(),
            _ => String::new(),
        },
        message,
        fix,
    }
}

// ---------------------------------------------------------------------------
// Locating a value of a scene that parsed, for messages about a scene that does
// not fit a program: serde_json walks to the value and stops there with an
// error, whose position is the value's.

/// A value in a scene file, located for messages about a scene that parsed
/// but does not fit a program.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneField {
    /// The `objects` array.
    Objects,
    /// `objects[i].KEY`.
    Object(usize, &'static str),
    /// `start.KEY`.
    Start(&'static str),
}

/// One step of a path into the JSON document.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Step {
    Key(&'static str),
    Index(usize),
}

/// Walks the document along its steps and fails at the end of them.
struct Seek<'p>(&'p [Step]);

/// The error [`Seek`] stops with once it reached the value.
const FOUND: &str = "found";

impl<'de> DeserializeSeed<'de> for Seek<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        match self.0.first() {
            None => Err(de::Error::custom(FOUND)),
            Some(Step::Key(_)) => d.deserialize_map(self),
            Some(Step::Index(_)) => d.deserialize_seq(self),
        }
    }
}

impl<'de> Visitor<'de> for Seek<'_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("the path of a scene value")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let [Step::Key(key), rest @ ..] = self.0 else {
            return Ok(());
        };
        while let Some(k) = map.next_key::<String>()? {
            if k == *key {
                return map.next_value_seed(Seek(rest));
            }
            map.next_value::<IgnoredAny>()?;
        }
        Ok(())
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let [Step::Index(index), rest @ ..] = self.0 else {
            return Ok(());
        };
        for _ in 0..*index {
            if seq.next_element::<IgnoredAny>()?.is_none() {
                return Ok(());
            }
        }
        seq.next_element_seed(Seek(rest)).map(|_| ())
    }
}

/// Line and column of `field` in the scene file `file` (read again; scenes are
/// small): where its value starts. `None` if the file cannot be read or has no
/// such value.
pub fn field_location(file: &Path, field: SceneField) -> Option<(usize, usize)> {
    let text = read_text(file, MAX_SCENE_FILE_BYTES).ok()?;
    let steps = match field {
        SceneField::Objects => vec![Step::Key("objects")],
        SceneField::Object(i, key) => vec![Step::Key("objects"), Step::Index(i), Step::Key(key)],
        SceneField::Start(key) => vec![Step::Key("start"), Step::Key(key)],
    };
    locate(strip_bom(&text), &steps)
}

fn locate(text: &str, steps: &[Step]) -> Option<(usize, usize)> {
    let mut de = serde_json::Deserializer::from_str(text);
    match Seek(steps).deserialize(&mut de) {
        Err(e) if e.to_string().starts_with(FOUND) => Some((e.line(), e.column() + 1)),
        _ => None,
    }
}

// ---------------------------------------------------------------------------
// Writer.

/// serde_json's pretty layout, but arrays (of numbers) on one line, so that every
/// field of a scene is on a line of its own.
struct SceneFormatter {
    indent: usize,
    in_array: bool,
    has_value: bool,
}

impl serde_json::ser::Formatter for SceneFormatter {
    fn begin_array<W: ?Sized + std::io::Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        self.in_array = true;
        self.has_value = false;
        w.write_all(b"[")
    }
    fn end_array<W: ?Sized + std::io::Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        if self.in_array {
            self.in_array = false;
            self.has_value = true;
            return w.write_all(b"]");
        }
        self.indent -= 1;
        if self.has_value {
            self.newline(w)?;
        }
        self.has_value = true;
        w.write_all(b"]")
    }
    fn begin_array_value<W: ?Sized + std::io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        if self.in_array {
            return w.write_all(if first { b"" } else { b", " });
        }
        w.write_all(if first { b"" } else { b"," })?;
        self.newline(w)
    }
    fn end_array_value<W: ?Sized + std::io::Write>(&mut self, _w: &mut W) -> std::io::Result<()> {
        self.has_value = true;
        Ok(())
    }
    fn begin_object<W: ?Sized + std::io::Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        if self.in_array {
            // An array of objects (`objects`) is laid out like an object.
            self.in_array = false;
            self.indent += 1;
            self.newline(w)?;
        }
        self.indent += 1;
        self.has_value = false;
        w.write_all(b"{")
    }
    fn end_object<W: ?Sized + std::io::Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        self.indent -= 1;
        if self.has_value {
            self.newline(w)?;
        }
        self.has_value = true;
        w.write_all(b"}")
    }
    fn begin_object_key<W: ?Sized + std::io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        w.write_all(if first { b"" } else { b"," })?;
        self.newline(w)
    }
    fn begin_object_value<W: ?Sized + std::io::Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        w.write_all(b": ")
    }
    fn end_object_value<W: ?Sized + std::io::Write>(&mut self, _w: &mut W) -> std::io::Result<()> {
        self.has_value = true;
        Ok(())
    }
}

impl SceneFormatter {
    fn newline<W: ?Sized + std::io::Write>(&self, w: &mut W) -> std::io::Result<()> {
        w.write_all(b"\n")?;
        for _ in 0..self.indent {
            w.write_all(b"  ")?;
        }
        Ok(())
    }
}

/// Formats a scene as pretty JSON of the shape [`parse_scene`] reads, arrays
/// of numbers on one line. Numbers keep every bit, so
/// `parse_scene(format_scene(s)) == s` for valid scenes; a non-finite value
/// (never in a parsed scene) is written as `null`, which is refused on reading.
pub fn format_scene(scene: &SceneFile) -> String {
    let formatter = SceneFormatter {
        indent: 0,
        in_array: false,
        has_value: false,
    };
    let mut out = Vec::new();
    let mut ser = serde_json::Serializer::with_formatter(&mut out, formatter);
    // Serialising plain structs of numbers and strings into memory cannot fail.
    let _ = scene.serialize(&mut ser);
    out.push(b'\n');
    String::from_utf8(out).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shape of the real data set, verbatim.
    const REAL: &str = r#"{"start": {"position": [0.4, 0.0, 0.3], "orientation_wxyz": [1.0, 0.0, 0.0, 0.0]}, "objects": [{"name": "target", "kind": "target", "position": [0.6, 0.1, 0.05], "orientation_wxyz": [0.7071068, 0.0, 0.0, 0.7071068], "radius": 0.04}]}"#;

    fn err(text: &str) -> SceneError {
        parse_scene("scene.json", text).unwrap_err()
    }

    fn msg(text: &str) -> String {
        let m = err(text).to_string();
        assert!(!m.contains('\n'), "message must be one line: {m}");
        assert!(
            m.starts_with("scene.json:"),
            "message must name the file: {m}"
        );
        assert!(m.contains("; fix: "), "message must give a fix: {m}");
        m
    }

    /// A two-object scene, one object per line; `second` is the text of the
    /// second object (line 3).
    fn two(second: &str) -> String {
        format!(
            "{{\"objects\": [\n  {{\"name\": \"a\", \"kind\": \"box\", \"position\": [0, 0, 0], \"orientation_wxyz\": [1, 0, 0, 0], \"radius\": 0.1}},\n  {second}\n]}}"
        )
    }

    fn obj(fields: &str) -> String {
        format!("{{\"name\": \"b\", \"kind\": \"box\", \"position\": [1, 2, 3], \"orientation_wxyz\": [1, 0, 0, 0], \"radius\": 0.1{fields}}}")
    }

    #[test]
    fn reads_real_data_set_shape() {
        let s = parse_scene("scene.json", REAL).unwrap();
        assert_eq!(
            s.start,
            Some(PoseF64 {
                position: [0.4, 0.0, 0.3],
                orientation_wxyz: [1.0, 0.0, 0.0, 0.0]
            })
        );
        assert_eq!(s.objects.len(), 1);
        let o = &s.objects[0];
        assert_eq!((o.name.as_str(), o.kind.as_str()), ("target", "target"));
        assert_eq!(o.pose.position, [0.6, 0.1, 0.05]);
        assert_eq!(o.radius, 0.04);
        assert_eq!((o.d_max, o.d_blend), (None, None));
    }

    #[test]
    fn start_is_optional_and_overrides_are_read() {
        let s = parse_scene("s", &two(&obj(", \"d_max\": 0.1, \"d_blend\": 0.15"))).unwrap();
        assert_eq!(s.start, None);
        assert_eq!(s.objects[1].d_max, Some(0.1));
        assert_eq!(s.objects[1].d_blend, Some(0.15));
        let s = parse_scene("s", "{\"start\": null, \"objects\": []}").unwrap();
        assert!(s.start.is_none() && s.objects.is_empty());
    }

    #[test]
    fn syntax_error_has_line_and_column() {
        let m = msg("{\"objects\": [\n  {\"name\": \"a\",, }\n]}");
        assert!(
            m.starts_with("scene.json:2:16: key must be a string; fix: check the JSON syntax"),
            "{m}"
        );
        assert!(matches!(
            err("{\"objects\": [NaN]}"),
            SceneError::Json { .. }
        ));
    }

    #[test]
    fn truncated_file() {
        let m = msg(&REAL[..REAL.len() - 5]);
        assert!(m.contains("EOF while parsing"), "{m}");
        assert!(m.contains("fix: the file ends too early"), "{m}");
        assert!(msg("").starts_with("scene.json:1:1: EOF"));
    }

    #[test]
    fn huge_number_is_refused() {
        let m = msg(&two(&obj("").replace("[1, 2, 3]", "[1e400, 2, 3]")));
        assert!(m.starts_with("scene.json:3:"), "{m}");
        assert!(
            m.contains("out of range; fix: check the JSON syntax")
                && m.contains("numbers within a 64-bit float"),
            "{m}"
        );
    }

    #[test]
    fn unknown_field_is_named() {
        let m = msg(&two(&obj(", \"colour\": \"red\"")));
        assert!(m.starts_with("scene.json:3:"), "{m}");
        assert!(m.contains("unknown field `colour`, expected one of"), "{m}");
        assert!(m.contains("objects[1].colour: unknown field"), "{m}");
        assert!(m.contains("unknown fields are refused"), "{m}");
        let m = msg("{\"objects\": [], \"extra\": 1}");
        assert!(m.contains("unknown field `extra`"), "{m}");
        let m = msg(
            r#"{"start": {"position": [0,0,0], "orientation_wxyz": [1,0,0,0], "frame": "w"}, "objects": []}"#,
        );
        assert!(m.contains("unknown field `frame`"), "{m}");
    }

    #[test]
    fn missing_duplicate_wrong_length_and_type() {
        let m = msg("{\"start\": null}");
        assert!(
            m.contains("missing field `objects`; fix: the shape is"),
            "{m}"
        );
        let m = msg(&two(&obj("").replace(", \"radius\": 0.1", "")));
        assert!(m.contains("missing field `radius`"), "{m}");
        let m = msg(&two(&obj(", \"radius\": 0.2")));
        assert!(
            m.contains("objects[1]: duplicate field `radius`; fix: the shape is"),
            "{m}"
        );
        let m = msg(&two(&obj("").replace("[1, 2, 3]", "[1, 2]")));
        assert!(
            m.contains("objects[1].position: invalid length 2")
                && m.contains("\"position\": [x,y,z]"),
            "{m}"
        );
        let m = msg(&two(&obj("").replace("\"b\"", "7")));
        assert!(
            m.contains("invalid type: integer `7`, expected a string"),
            "{m}"
        );
        assert!(m.contains("fix: the shape is"), "{m}");
    }

    #[test]
    fn zero_and_non_unit_quaternion_with_path_and_location() {
        let m = msg(&two(&obj("").replace("[1, 0, 0, 0]", "[0, 0, 0, 0]")));
        assert_eq!(
            m,
            "scene.json:3:86: objects[1].orientation_wxyz: quaternion is zero; fix: fill in the orientation as [w, x, y, z] (identity is [1, 0, 0, 0])"
        );
        let m = msg(&two(&obj("").replace("[1, 0, 0, 0]", "[0.61, 0, 0, 0]")));
        assert!(
            m.starts_with("scene.json:3:89: objects[1].orientation_wxyz: quaternion norm 0.61 is not 1 (±1e-3); fix: normalise"),
            "{m}"
        );
        let m = msg(
            r#"{"start": {"position": [0,0,0], "orientation_wxyz": [2,0,0,0]}, "objects": []}"#,
        );
        assert!(
            m.starts_with("scene.json:1:62: start.orientation_wxyz: quaternion norm 2"),
            "{m}"
        );
    }

    #[test]
    fn radius_must_be_non_negative() {
        let m = msg(&two(&obj("").replace("0.1}", "-0.01}")));
        assert!(m.starts_with("scene.json:3:"), "{m}");
        assert!(
            m.contains("objects[1].radius: radius -0.01 is not a finite number >= 0"),
            "{m}"
        );
        assert!(parse_scene("s", &two(&obj("").replace("0.1}", "0}"))).is_ok());
    }

    #[test]
    fn empty_and_long_names() {
        let m = msg(&two(&obj("").replace("\"b\"", "\"\"")));
        assert!(
            m.contains("objects[1].name: name is empty; fix: give every object a name"),
            "{m}"
        );
        let m = msg(&two(&obj("").replace("\"box\"", "\"  \"")));
        assert!(m.contains("objects[1].kind: kind is empty"), "{m}");
        let m = msg(&two(&obj("").replace("\"b\"", "\"sixteen_bytes_xx\"")));
        assert!(
            m.contains("objects[1].name: name is 16 bytes, more than 15; fix: shorten it (the core stores names and kinds in 16-byte strings)"),
            "{m}"
        );
        // 15 bytes are fine; multi-byte characters count in bytes.
        assert!(parse_scene("s", &two(&obj("").replace("\"b\"", "\"fifteen_bytes_x\""))).is_ok());
        let m = msg(&two(&obj("").replace("\"box\"", "\"ééééééééé\"")));
        assert!(m.contains("kind is 18 bytes"), "{m}");
    }

    #[test]
    fn duplicate_name() {
        let m = msg(&two(&obj("").replace("\"b\"", "\"a\"")));
        assert_eq!(
            m,
            "scene.json:3:12: objects[1].name: object name `a` is already used by objects[0]; fix: give every object a unique name"
        );
    }

    #[test]
    fn d_max_and_d_blend_checks() {
        let m = msg(&two(&obj(", \"d_max\": 0")));
        assert!(
            m.contains("objects[1].d_max: d_max 0 is not a positive number"),
            "{m}"
        );
        let m = msg(&two(&obj(", \"d_max\": -0.1")));
        assert!(m.contains("d_max -0.1 is not a positive number"), "{m}");
        let m = msg(&two(&obj(", \"d_blend\": -1")));
        assert!(
            m.contains("objects[1].d_blend: d_blend -1 is not a positive"),
            "{m}"
        );
        let m = msg(&two(&obj(", \"d_max\": 0.2, \"d_blend\": 0.1")));
        assert!(m.starts_with("scene.json:3:"), "{m}");
        assert!(
            m.contains("objects[1].d_blend: d_blend 0.1 is smaller than d_max 0.2; fix: make d_blend at least d_max"),
            "{m}"
        );
        // Equal is allowed.
        assert!(parse_scene("s", &two(&obj(", \"d_max\": 0.2, \"d_blend\": 0.2"))).is_ok());
    }

    #[test]
    fn locate_finds_the_start_of_a_value_or_nothing() {
        let text = r#"{"a": {"x": "q\"}[,", "b": [1, {"c": [true, null]}, "z"]}, "objects": [ 5 , [6] ], "start": {"position": [1,2,3]}}"#;
        // One line: the column says where the value starts.
        let at = |p: &[Step]| {
            locate(text, p).map(|(line, column)| (line, &text[column - 1..column + 2]))
        };
        assert_eq!(
            at(&[Step::Key("objects"), Step::Index(1)]),
            Some((1, "[6]"))
        );
        assert_eq!(
            at(&[Step::Key("objects"), Step::Index(0)]),
            Some((1, "5 ,"))
        );
        assert_eq!(
            at(&[Step::Key("start"), Step::Key("position")]),
            Some((1, "[1,"))
        );
        assert_eq!(at(&[Step::Key("objects"), Step::Index(2)]), None);
        assert_eq!(at(&[Step::Key("nope")]), None);
        assert_eq!(at(&[Step::Key("a"), Step::Index(0)]), None);
        assert_eq!(locate("", &[Step::Key("a")]), None);
        assert_eq!(locate("{\"a\"", &[Step::Key("b")]), None);
        assert_eq!(locate("{\n\"b\":\n  [1]}", &[Step::Key("b")]), Some((3, 3)));
    }

    #[test]
    fn read_scene_from_file_and_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("scene.json");
        std::fs::write(&p, format!("\u{feff}{REAL}")).unwrap();
        assert_eq!(read_scene(&p).unwrap().objects.len(), 1);

        let e = read_scene(&dir.path().join("nope.json")).unwrap_err();
        assert!(matches!(e, SceneError::Unreadable { .. }));
        assert!(e.to_string().contains("nope.json: cannot read:"), "{e}");

        std::fs::write(&p, b"{\"objects\": [\n{\"name\": \"\xc3\x28\"}]}").unwrap();
        let m = read_scene(&p).unwrap_err().to_string();
        assert!(
            m.ends_with("scene.json:2:11: text is not valid UTF-8; fix: save the file as UTF-8"),
            "{m}"
        );
    }

    #[test]
    fn format_scene_round_trips() {
        let scene = SceneFile {
            start: Some(PoseF64 {
                position: [0.4, -0.0, 1e-7],
                orientation_wxyz: [0.5, -0.5, 0.5, -0.5],
            }),
            objects: vec![
                ObjectF64 {
                    name: "a\"b\\c\té".to_string(),
                    kind: "target".to_string(),
                    pose: PoseF64 {
                        position: [0.1 + 0.2, 123456.789, -3.0],
                        orientation_wxyz: [
                            std::f64::consts::FRAC_1_SQRT_2,
                            0.0,
                            0.0,
                            std::f64::consts::FRAC_1_SQRT_2,
                        ],
                    },
                    radius: 0.04,
                    d_max: Some(0.1),
                    d_blend: Some(0.15),
                },
                ObjectF64 {
                    name: "obstacle_1".to_string(),
                    kind: "obstacle".to_string(),
                    pose: PoseF64 {
                        position: [1e16, 0.0, 5e-324],
                        orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
                    },
                    radius: 0.0,
                    d_max: None,
                    d_blend: Some(0.2),
                },
            ],
        };
        let text = format_scene(&scene);
        assert_eq!(parse_scene("s", &text).unwrap(), scene);
        // Bit-exact, not just ==, which would accept -0 for 0.
        let back = parse_scene("s", &text).unwrap();
        let bits = |s: &SceneFile| s.start.as_ref().unwrap().position.map(f64::to_bits);
        assert_eq!(bits(&back), bits(&scene));

        let empty = SceneFile {
            start: None,
            objects: vec![],
        };
        assert_eq!(format_scene(&empty), "{\n  \"objects\": []\n}\n");
        assert_eq!(parse_scene("s", &format_scene(&empty)).unwrap(), empty);

        let real = parse_scene("s", REAL).unwrap();
        let text = format_scene(&real);
        assert!(text.contains("\"position\": [0.6, 0.1, 0.05],"), "{text}");
        assert_eq!(parse_scene("s", &text).unwrap(), real);
    }

    #[test]
    fn format_scene_writes_null_for_non_finite_which_is_refused() {
        let mut s = parse_scene("s", REAL).unwrap();
        s.objects[0].radius = f64::NAN;
        let text = format_scene(&s);
        assert!(text.contains("\"radius\": null"), "{text}");
        assert!(matches!(
            parse_scene("s", &text),
            Err(SceneError::Json { .. })
        ));
    }
}
