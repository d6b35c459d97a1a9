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
//! unit within the core's [`UNIT_TOLERANCE`](teachonce_core::UNIT_TOLERANCE); values are returned as written.

use std::path::Path;

use serde::Deserialize;
use teachonce_core::UNIT_TOLERANCE;

use crate::convert::MAX_NAME_BYTES;
use crate::format::demo_csv::{
    fmt_computed, read_text, strip_bom, validate_quaternion, QuaternionProblem, TextError,
};

/// A pose in the world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseF64 {
    /// Metres.
    pub position: [f64; 3],
    /// Unit quaternion, scalar first.
    pub orientation_wxyz: [f64; 4],
}

/// One object of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectF64 {
    /// Unique within the scene, 1 to [`MAX_NAME_BYTES`] bytes.
    pub name: String,
    /// 1 to [`MAX_NAME_BYTES`] bytes.
    pub kind: String,
    pub pose: PoseF64,
    /// Hull radius in metres, `>= 0`.
    pub radius: f64,
    /// Per-object override in metres, `> 0`.
    pub d_max: Option<f64>,
    /// Per-object override in metres, `> 0` and `>= d_max` when both are set.
    pub d_blend: Option<f64>,
}

/// A validated scene file.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneFile {
    pub start: Option<PoseF64>,
    pub objects: Vec<ObjectF64>,
}

/// What is wrong with a value that is valid JSON of the right shape.
/// Display is `what; fix: what to do`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneProblem {
    #[error("value {value} is not a finite number; fix: write a finite number in metres")]
    NonFinite { value: f64 },
    #[error("quaternion is zero; fix: fill in the orientation as [w, x, y, z] (identity is [1, 0, 0, 0])")]
    ZeroQuaternion,
    #[error("quaternion norm {} is not 1 (±{UNIT_TOLERANCE:e}); fix: normalise the quaternion and check the order is [w, x, y, z]", fmt_computed(*.norm))]
    NonUnitQuaternion { norm: f64 },
    #[error("radius {value} is not a finite number >= 0; fix: give the hull radius in metres (0 for a point)")]
    BadRadius { value: f64 },
    #[error("{what} is empty; fix: give every object a {what}")]
    Empty { what: &'static str },
    #[error("{what} is {len} bytes, more than {MAX_NAME_BYTES}; fix: shorten it (the core stores names and kinds in 16-byte strings)")]
    TooLong { what: &'static str, len: usize },
    #[error("object name `{name}` is already used by objects[{first}]; fix: give every object a unique name")]
    DuplicateName { name: String, first: usize },
    #[error("{what} {value} is not a positive number; fix: give {what} in metres, > 0, or leave it out to use the default")]
    NotPositive { what: &'static str, value: f64 },
    #[error("d_blend {d_blend} is smaller than d_max {d_max}; fix: make d_blend at least d_max (the blend band lies outside the object region)")]
    BlendBelowMax { d_blend: f64, d_max: f64 },
}

/// A problem with a scene file. Display is one line,
/// `FILE:LINE:COLUMN: [path: ]what is wrong; fix: what to do`.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("{file}: cannot read: {cause}; fix: check the path and the permissions")]
    Unreadable { file: String, cause: std::io::Error },
    #[error("{file}:{line}:{column}: text is not valid UTF-8; fix: save the file as UTF-8")]
    NotUtf8 {
        file: String,
        line: usize,
        column: usize,
    },
    /// Syntax or shape error reported by the JSON parser.
    #[error("{file}:{line}:{column}: {message}; fix: {fix}")]
    Json {
        file: String,
        line: usize,
        column: usize,
        message: String,
        fix: &'static str,
    },
    /// A value of the right type but not acceptable; `path` is like
    /// `objects[1].orientation_wxyz`, `location` is (line, column) of the
    /// value when known.
    #[error("{file}{}: {path}: {problem}", fmt_location(.location))]
    Invalid {
        file: String,
        location: Option<(usize, usize)>,
        path: String,
        problem: SceneProblem,
    },
}

fn fmt_location(location: &Option<(usize, usize)>) -> String {
    location.map_or_else(String::new, |(l, c)| format!(":{l}:{c}"))
}

// The on-disk shape. Kept private: the public types group the pose, which
// `#[serde(flatten)]` could express but not together with
// `deny_unknown_fields`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScene {
    #[serde(default)]
    start: Option<RawPose>,
    objects: Vec<RawObject>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPose {
    position: [f64; 3],
    orientation_wxyz: [f64; 4],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObject {
    name: String,
    kind: String,
    position: [f64; 3],
    orientation_wxyz: [f64; 4],
    radius: f64,
    #[serde(default)]
    d_max: Option<f64>,
    #[serde(default)]
    d_blend: Option<f64>,
}

impl From<RawPose> for PoseF64 {
    fn from(p: RawPose) -> Self {
        PoseF64 {
            position: p.position,
            orientation_wxyz: p.orientation_wxyz,
        }
    }
}

/// Reads and validates a scene file; messages name `path` as given.
pub fn read_scene(path: &Path) -> Result<SceneFile, SceneError> {
    let file = path.display().to_string();
    match read_text(path) {
        Ok(text) => parse_scene(&file, &text),
        Err(TextError::Io(cause)) => Err(SceneError::Unreadable { file, cause }),
        Err(TextError::NotUtf8 { line, column }) => Err(SceneError::NotUtf8 { file, line, column }),
    }
}

/// Parses and validates scene JSON; `name` stands for the file in messages.
pub fn parse_scene(name: &str, text: &str) -> Result<SceneFile, SceneError> {
    let text = strip_bom(text);
    let raw: RawScene = serde_json::from_str(text).map_err(|e| json_error(name, &e))?;
    let scene = SceneFile {
        start: raw.start.map(PoseF64::from),
        objects: raw
            .objects
            .into_iter()
            .map(|o| ObjectF64 {
                name: o.name,
                kind: o.kind,
                pose: PoseF64 {
                    position: o.position,
                    orientation_wxyz: o.orientation_wxyz,
                },
                radius: o.radius,
                d_max: o.d_max,
                d_blend: o.d_blend,
            })
            .collect(),
    };
    validate_scene(&scene).map_err(|(path, problem)| SceneError::Invalid {
        file: name.to_string(),
        location: locate(text, &path).map(|off| line_column(text, off)),
        path: fmt_path(&path),
        problem,
    })?;
    Ok(scene)
}

fn json_error(name: &str, e: &serde_json::Error) -> SceneError {
    // serde_json appends " at line L column C"; we print the location first.
    let full = e.to_string();
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    let message = full.strip_suffix(&suffix).unwrap_or(&full).to_string();
    let fix = match e.classify() {
        serde_json::error::Category::Eof => {
            "the file ends too early: close every bracket and brace, or copy the file again"
        }
        serde_json::error::Category::Syntax if message.contains("out of range") => {
            "the number is too large for a 64-bit float; check its exponent"
        }
        serde_json::error::Category::Syntax => {
            "check the JSON syntax there (commas, brackets, double quotes; NaN and Infinity are not JSON)"
        }
        _ if message.starts_with("unknown field") => {
            "remove or rename the field (unknown fields are refused so a misspelt setting is not ignored)"
        }
        _ if message.starts_with("missing field") => {
            "add the field; each object needs name, kind, position, orientation_wxyz and radius"
        }
        _ if message.starts_with("duplicate field") => "keep only one of the two",
        _ if message.starts_with("invalid length") => {
            "position is [x, y, z] in metres and orientation_wxyz is [w, x, y, z]"
        }
        _ => {
            "the shape is {\"start\": {\"position\": [x,y,z], \"orientation_wxyz\": [w,x,y,z]}, \"objects\": [{\"name\", \"kind\", \"position\", \"orientation_wxyz\", \"radius\"}]}"
        }
    };
    SceneError::Json {
        file: name.to_string(),
        line: e.line().max(1),
        // serde_json says column 0 before the first character of a line.
        column: e.column().max(1),
        message,
        fix,
    }
}

/// One step of a path into the JSON document.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Seg {
    Key(&'static str),
    Index(usize),
}

fn fmt_path(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) if s.is_empty() => s.push_str(k),
            Seg::Key(k) => {
                s.push('.');
                s.push_str(k);
            }
            Seg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

type Located = (Vec<Seg>, SceneProblem);

fn validate_scene(scene: &SceneFile) -> Result<(), Located> {
    if let Some(start) = &scene.start {
        validate_pose(start, &[Seg::Key("start")])?;
    }
    for (i, o) in scene.objects.iter().enumerate() {
        let at = |key| vec![Seg::Key("objects"), Seg::Index(i), Seg::Key(key)];
        for (key, what, text) in [("name", "name", &o.name), ("kind", "kind", &o.kind)] {
            if text.trim().is_empty() {
                return Err((at(key), SceneProblem::Empty { what }));
            }
            if text.len() > MAX_NAME_BYTES {
                let len = text.len();
                return Err((at(key), SceneProblem::TooLong { what, len }));
            }
        }
        if let Some(first) = scene.objects.iter().take(i).position(|p| p.name == o.name) {
            let name = o.name.clone();
            return Err((at("name"), SceneProblem::DuplicateName { name, first }));
        }
        validate_pose(&o.pose, &[Seg::Key("objects"), Seg::Index(i)])?;
        if !(o.radius.is_finite() && o.radius >= 0.0) {
            return Err((at("radius"), SceneProblem::BadRadius { value: o.radius }));
        }
        for (key, value) in [("d_max", o.d_max), ("d_blend", o.d_blend)] {
            match value {
                Some(v) if !v.is_finite() => {
                    return Err((at(key), SceneProblem::NonFinite { value: v }));
                }
                Some(v) if v <= 0.0 => {
                    return Err((
                        at(key),
                        SceneProblem::NotPositive {
                            what: key,
                            value: v,
                        },
                    ));
                }
                _ => {}
            }
        }
        if let (Some(d_max), Some(d_blend)) = (o.d_max, o.d_blend) {
            if d_blend < d_max {
                return Err((
                    at("d_blend"),
                    SceneProblem::BlendBelowMax { d_blend, d_max },
                ));
            }
        }
    }
    Ok(())
}

fn validate_pose(pose: &PoseF64, prefix: &[Seg]) -> Result<(), Located> {
    let at = |key, index: Option<usize>| {
        let mut p = prefix.to_vec();
        p.push(Seg::Key(key));
        p.extend(index.map(Seg::Index));
        p
    };
    let components = pose
        .position
        .iter()
        .enumerate()
        .map(|(i, v)| ("position", i, v))
        .chain(
            pose.orientation_wxyz
                .iter()
                .enumerate()
                .map(|(i, v)| ("orientation_wxyz", i, v)),
        );
    for (key, i, &value) in components {
        if !value.is_finite() {
            return Err((at(key, Some(i)), SceneProblem::NonFinite { value }));
        }
    }
    validate_quaternion(&pose.orientation_wxyz).map_err(|p| {
        let problem = match p {
            QuaternionProblem::Zero => SceneProblem::ZeroQuaternion,
            QuaternionProblem::NotUnit { norm } => SceneProblem::NonUnitQuaternion { norm },
        };
        (at("orientation_wxyz", None), problem)
    })
}

// ---------------------------------------------------------------------------
// Locating a value in the text, so semantic errors get a line and column
// like syntax errors do. Only run on text serde_json accepted, so the
// structure is valid and nesting is shallow (serde_json caps it at 128); any
// surprise just yields `None`.

/// Byte offset of the value at `path`.
fn locate(text: &str, path: &[Seg]) -> Option<usize> {
    let mut i = 0;
    find(text.as_bytes(), &mut i, path)
}

fn skip_ws(b: &[u8], i: &mut usize) {
    while matches!(b.get(*i), Some(b' ' | b'\t' | b'\n' | b'\r')) {
        *i += 1;
    }
}

fn find(b: &[u8], i: &mut usize, path: &[Seg]) -> Option<usize> {
    skip_ws(b, i);
    let Some((seg, rest)) = path.split_first() else {
        return Some(*i);
    };
    match (seg, *b.get(*i)?) {
        (Seg::Key(key), b'{') => {
            *i += 1;
            loop {
                skip_ws(b, i);
                match *b.get(*i)? {
                    b'}' => return None,
                    b',' => {
                        *i += 1;
                        skip_ws(b, i);
                    }
                    _ => {}
                }
                let k = skip_string(b, i)?;
                skip_ws(b, i);
                if *b.get(*i)? != b':' {
                    return None;
                }
                *i += 1;
                if k == key.as_bytes() {
                    return find(b, i, rest);
                }
                skip_value(b, i)?;
            }
        }
        (Seg::Index(n), b'[') => {
            *i += 1;
            let mut index = 0;
            loop {
                skip_ws(b, i);
                match *b.get(*i)? {
                    b']' => return None,
                    b',' => *i += 1,
                    _ => {}
                }
                if index == *n {
                    return find(b, i, rest);
                }
                skip_value(b, i)?;
                index += 1;
            }
        }
        _ => None,
    }
}

/// Skips a string starting at `"`, returning its raw (unescaped) content.
fn skip_string<'a>(b: &'a [u8], i: &mut usize) -> Option<&'a [u8]> {
    if *b.get(*i)? != b'"' {
        return None;
    }
    let start = *i + 1;
    *i = start;
    loop {
        match *b.get(*i)? {
            b'"' => {
                let s = b.get(start..*i)?;
                *i += 1;
                return Some(s);
            }
            b'\\' => *i += 2,
            _ => *i += 1,
        }
    }
}

fn skip_value(b: &[u8], i: &mut usize) -> Option<()> {
    skip_ws(b, i);
    match *b.get(*i)? {
        b'"' => skip_string(b, i).map(|_| ()),
        open @ (b'{' | b'[') => {
            let close = if open == b'{' { b'}' } else { b']' };
            *i += 1;
            loop {
                skip_ws(b, i);
                match *b.get(*i)? {
                    c if c == close => {
                        *i += 1;
                        return Some(());
                    }
                    b',' => *i += 1,
                    _ => {
                        if open == b'{' {
                            skip_string(b, i)?;
                            skip_ws(b, i);
                            if *b.get(*i)? != b':' {
                                return None;
                            }
                            *i += 1;
                        }
                        skip_value(b, i)?;
                    }
                }
            }
        }
        _ => {
            // Number, true, false or null: runs up to a delimiter.
            let start = *i;
            while !matches!(
                b.get(*i),
                None | Some(b',' | b']' | b'}' | b' ' | b'\t' | b'\n' | b'\r')
            ) {
                *i += 1;
            }
            (*i > start).then_some(())
        }
    }
}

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

/// Line and column of `field` in the scene file `file` (read again; scenes are
/// small). `None` if the file cannot be read or has no such value.
pub fn field_location(file: &Path, field: SceneField) -> Option<(usize, usize)> {
    let text = read_text(file).ok()?;
    let text = strip_bom(&text);
    let path = match field {
        SceneField::Objects => vec![Seg::Key("objects")],
        SceneField::Object(i, key) => vec![Seg::Key("objects"), Seg::Index(i), Seg::Key(key)],
        SceneField::Start(key) => vec![Seg::Key("start"), Seg::Key(key)],
    };
    locate(text, &path).map(|off| line_column(text, off))
}

/// 1-based line and column (in characters) of byte offset `off`.
fn line_column(text: &str, off: usize) -> (usize, usize) {
    let before = text.get(..off).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |p| p + 1);
    let column = before.get(line_start..).map_or(0, |s| s.chars().count()) + 1;
    (line, column)
}

// ---------------------------------------------------------------------------
// Writer.

/// Formats a scene as pretty JSON of the shape [`parse_scene`] reads, arrays
/// on one line. Numbers use Rust's shortest round-trip form, so
/// `parse_scene(format_scene(s)) == s` for valid scenes; a non-finite value
/// (never in a validated scene) is written as `null`, which is refused on
/// reading.
pub fn format_scene(scene: &SceneFile) -> String {
    let mut s = String::from("{\n");
    if let Some(p) = &scene.start {
        s.push_str("  \"start\": {\n");
        s.push_str(&format!("    \"position\": {},\n", json_array(&p.position)));
        s.push_str(&format!(
            "    \"orientation_wxyz\": {}\n",
            json_array(&p.orientation_wxyz)
        ));
        s.push_str("  },\n");
    }
    s.push_str("  \"objects\": [");
    for (i, o) in scene.objects.iter().enumerate() {
        s.push_str(if i == 0 { "\n    {\n" } else { ",\n    {\n" });
        let mut fields = vec![
            ("name", json_string(&o.name)),
            ("kind", json_string(&o.kind)),
            ("position", json_array(&o.pose.position)),
            ("orientation_wxyz", json_array(&o.pose.orientation_wxyz)),
            ("radius", json_number(o.radius)),
        ];
        fields.extend(o.d_max.map(|v| ("d_max", json_number(v))));
        fields.extend(o.d_blend.map(|v| ("d_blend", json_number(v))));
        let body: Vec<String> = fields
            .into_iter()
            .map(|(k, v)| format!("      \"{k}\": {v}"))
            .collect();
        s.push_str(&body.join(",\n"));
        s.push_str("\n    }");
    }
    if !scene.objects.is_empty() {
        s.push_str("\n  ");
    }
    s.push_str("]\n}\n");
    s
}

fn json_number(v: f64) -> String {
    if v.is_finite() {
        // Debug, unlike Display, switches to exponent form for tiny/huge
        // values (valid JSON) and still round-trips exactly.
        format!("{v:?}")
    } else {
        "null".to_string()
    }
}

fn json_array(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|&x| json_number(x)).collect();
    format!("[{}]", items.join(", "))
}

fn json_string(text: &str) -> String {
    let mut s = String::with_capacity(text.len() + 2);
    s.push('"');
    for c in text.chars() {
        match c {
            '"' => s.push_str("\\\""),
            '\\' => s.push_str("\\\\"),
            '\n' => s.push_str("\\n"),
            '\t' => s.push_str("\\t"),
            '\r' => s.push_str("\\r"),
            c if u32::from(c) < 0x20 => s.push_str(&format!("\\u{:04x}", u32::from(c))),
            c => s.push(c),
        }
    }
    s.push('"');
    s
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
            m.contains("out of range; fix: the number is too large"),
            "{m}"
        );
    }

    #[test]
    fn unknown_field_is_named() {
        let m = msg(&two(&obj(", \"colour\": \"red\"")));
        assert!(m.starts_with("scene.json:3:"), "{m}");
        assert!(m.contains("unknown field `colour`, expected one of"), "{m}");
        assert!(m.contains("fix: remove or rename the field"), "{m}");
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
            m.contains("missing field `objects`; fix: add the field"),
            "{m}"
        );
        let m = msg(&two(&obj("").replace(", \"radius\": 0.1", "")));
        assert!(m.contains("missing field `radius`"), "{m}");
        let m = msg(&two(&obj(", \"radius\": 0.2")));
        assert!(
            m.contains("duplicate field `radius`; fix: keep only one"),
            "{m}"
        );
        let m = msg(&two(&obj("").replace("[1, 2, 3]", "[1, 2]")));
        assert!(
            m.contains("invalid length 2") && m.contains("position is [x, y, z]"),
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
            "scene.json:3:75: objects[1].orientation_wxyz: quaternion is zero; fix: fill in the orientation as [w, x, y, z] (identity is [1, 0, 0, 0])"
        );
        let m = msg(&two(&obj("").replace("[1, 0, 0, 0]", "[0.61, 0, 0, 0]")));
        assert!(
            m.starts_with("scene.json:3:75: objects[1].orientation_wxyz: quaternion norm 0.61 is not 1 (±1e-3); fix: normalise"),
            "{m}"
        );
        let m = msg(
            r#"{"start": {"position": [0,0,0], "orientation_wxyz": [2,0,0,0]}, "objects": []}"#,
        );
        assert!(
            m.starts_with("scene.json:1:53: start.orientation_wxyz: quaternion norm 2"),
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
    fn non_finite_values_are_caught_by_validation() {
        // JSON cannot carry NaN/inf, but validation also guards scenes built
        // in code (e.g. before format_scene).
        let mut s = parse_scene("s", REAL).unwrap();
        s.objects[0].pose.position[2] = f64::NAN;
        let (path, problem) = validate_scene(&s).unwrap_err();
        assert_eq!(fmt_path(&path), "objects[0].position[2]");
        assert!(matches!(problem, SceneProblem::NonFinite { .. }));
        s.objects[0].pose.position[2] = 0.0;
        s.objects[0].radius = f64::INFINITY;
        let (path, problem) = validate_scene(&s).unwrap_err();
        assert_eq!(fmt_path(&path), "objects[0].radius");
        assert_eq!(
            problem,
            SceneProblem::BadRadius {
                value: f64::INFINITY
            }
        );
        s.objects[0].radius = 0.1;
        s.objects[0].d_blend = Some(f64::NAN);
        let (path, _) = validate_scene(&s).unwrap_err();
        assert_eq!(fmt_path(&path), "objects[0].d_blend");
        s.objects[0].d_blend = None;
        s.start.as_mut().unwrap().orientation_wxyz[1] = f64::NEG_INFINITY;
        let (path, problem) = validate_scene(&s).unwrap_err();
        assert_eq!(fmt_path(&path), "start.orientation_wxyz[1]");
        assert_eq!(
            problem.to_string(),
            "value -inf is not a finite number; fix: write a finite number in metres"
        );
    }

    #[test]
    fn locate_handles_nesting_strings_and_missing_paths() {
        let text =
            r#"{"a": {"x": "q\"}[,", "b": [1, {"c": [true, null]}, "z"]}, "objects": [ 5 , [6] ]}"#;
        let at = |p: &[Seg]| locate(text, p).map(|o| &text[o..o + 3]);
        assert_eq!(at(&[Seg::Key("objects"), Seg::Index(1)]), Some("[6]"));
        assert_eq!(at(&[Seg::Key("objects"), Seg::Index(0)]), Some("5 ,"));
        assert_eq!(at(&[Seg::Key("objects"), Seg::Index(2)]), None);
        assert_eq!(at(&[Seg::Key("nope")]), None);
        assert_eq!(at(&[Seg::Key("a"), Seg::Index(0)]), None);
        assert_eq!(locate("", &[Seg::Key("a")]), None);
        assert_eq!(locate("{\"a\"", &[Seg::Key("b")]), None);
        assert_eq!(line_column("ab\ncé\nx", 7), (3, 1));
        assert_eq!(line_column("ab\ncé\nx", 3), (2, 1));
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
