//! The demonstration CSV: its reader, its writer, and the one pose-CSV writer
//! that the adapted trajectory CSV shares.
//!
//! # Input format
//!
//! ```text
//! # recorded 2024-05-02, UR5e, tool frame
//! t,x,y,z,qw,qx,qy,qz,gripper
//! 0.00,0.400,0.000,0.300,1,0,0,0,0
//! 0.01,0.401,0.000,0.299,1,0,0,0,0
//! ```
//!
//! * The header row is the first line that is neither blank nor a `#`
//!   comment. Comment and blank lines are skipped anywhere in the file.
//! * Columns are found by name (ASCII case-insensitive, surrounding spaces
//!   ignored), in any order: `t` (seconds), `x,y,z` (metres), the orientation
//!   quaternion `qw,qx,qy,qz` (so both `qw,qx,qy,qz` and `qx,qy,qz,qw` layouts
//!   work), and optionally `gripper`.
//! * An optional `segment` column is accepted and ignored, so that the output
//!   of `teachonce adapt` ([`crate::format::adapted_csv::format_trajectory`]) can be fed back in as a
//!   demonstration.
//! * Any other column is refused with the list of accepted ones: silently
//!   dropping a column could hide data the user expected to be used.
//! * Fields are separated by commas; quoting is not supported (all fields are
//!   numbers). An empty `gripper` field reads as `None`, matching what
//!   [`crate::format::adapted_csv::format_trajectory`] writes for rows without a gripper value.
//! * Times must strictly increase; quaternions must be unit within
//!   the core's [`UNIT_TOLERANCE`]. Values are returned as written (not
//!   renormalised).

use std::fmt::Write as _;
use std::io;
use std::path::Path;

use teachonce_core::UNIT_TOLERANCE;

use crate::format::program_file::MAX_SAMPLES;

// ---------------------------------------------------------------------------
// Shared validation, also used by `scene`.

/// Below this norm a quaternion carries no direction at all (typically an
/// unfilled orientation), which deserves its own message.
const ZERO_NORM: f64 = 1e-9;

/// Why a quaternion is not a valid orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum QuaternionProblem {
    Zero,
    NotUnit { norm: f64 },
}

/// Checks that `q` (any component order) is a unit quaternion.
pub(crate) fn validate_quaternion(q: &[f64; 4]) -> Result<(), QuaternionProblem> {
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if norm < ZERO_NORM {
        Err(QuaternionProblem::Zero)
    } else if (norm - 1.0).abs() <= f64::from(UNIT_TOLERANCE) {
        Ok(())
    } else {
        // Also reached for NaN/inf norms, which fail the comparison above.
        Err(QuaternionProblem::NotUnit { norm })
    }
}

/// Formats a computed value for a message: a few decimals, no float noise.
pub(crate) fn fmt_computed(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if (s == "0" || s == "-0") && v != 0.0 {
        // Too small for 4 decimals: exponent form keeps it visible.
        format!("{v:.2e}")
    } else {
        s.to_string()
    }
}

/// Why a text file could not be read.
#[derive(Debug)]
pub(crate) enum TextError {
    Io(io::Error),
    /// More bytes than the file may hold (at least `len`).
    TooLarge {
        len: u64,
    },
    /// The file is not UTF-8.
    NotUtf8 {
        /// 1-based line number.
        line: usize,
        /// 1-based byte column of the first invalid byte.
        column: usize,
    },
}

/// Why a bounded read ([`read_bounded`]) failed.
#[derive(Debug)]
pub(crate) enum ReadError {
    Io(io::Error),
    /// More bytes than the file may hold (at least `len`).
    TooLarge {
        len: u64,
    },
}

/// Reads at most `cap` bytes of `path`: memory is bounded by what the file may hold,
/// not by the file. A file that says it is larger is refused before a byte is read,
/// and reading stops past the bound (a pipe or `/dev/zero` says nothing in advance).
pub(crate) fn read_bounded(path: &Path, cap: u64) -> Result<Vec<u8>, ReadError> {
    let len = std::fs::metadata(path).map_err(ReadError::Io)?.len();
    if len > cap {
        return Err(ReadError::TooLarge { len });
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| io::Read::read_to_end(&mut io::Read::take(f, cap + 1), &mut bytes))
        .map_err(ReadError::Io)?;
    match bytes.len() as u64 {
        len if len > cap => Err(ReadError::TooLarge { len }),
        _ => Ok(bytes),
    }
}

/// Reads a UTF-8 text file of at most `cap` bytes, locating the first invalid byte
/// for the message.
pub(crate) fn read_text(path: &Path, cap: u64) -> Result<String, TextError> {
    match read_bounded(path, cap) {
        Ok(bytes) => text_of(bytes),
        Err(ReadError::Io(cause)) => Err(TextError::Io(cause)),
        Err(ReadError::TooLarge { len }) => Err(TextError::TooLarge { len }),
    }
}

/// What a file that is not a demonstration CSV holds instead, when it is one of
/// the files teachonce itself uses: (what it is, the fix).
fn foreign_kind(bytes: &[u8]) -> Option<(&'static str, &'static str)> {
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
    if bytes.starts_with(&crate::format::program_file::MAGIC) {
        Some((
            "a teachonce program file (written by `teachonce learn`), not a demonstration CSV",
            "pass the recorded demonstration CSV to `learn`; a program goes to `adapt`, `inspect`, `plot` or `push`",
        ))
    } else if matches!(first, Some(b'{' | b'[')) {
        Some((
            "JSON, not a demonstration CSV (a scene file?)",
            "pass the demonstration CSV here and the scene with --scene",
        ))
    } else {
        None
    }
}

/// The bytes as UTF-8 text, locating the first invalid byte for the message.
fn text_of(bytes: Vec<u8>) -> Result<String, TextError> {
    String::from_utf8(bytes).map_err(|e| {
        let valid = e.utf8_error().valid_up_to();
        let before = e.as_bytes().get(..valid).unwrap_or_default();
        let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
        let line_start = before
            .iter()
            .rposition(|&b| b == b'\n')
            .map_or(0, |i| i + 1);
        // The prefix is valid UTF-8, so this counts characters, not bytes.
        let column = std::str::from_utf8(before.get(line_start..).unwrap_or_default())
            .map_or(1, |s| s.chars().count() + 1);
        TextError::NotUtf8 { line, column }
    })
}

/// Drops a UTF-8 byte order mark, which spreadsheet exports like to add.
pub(crate) fn strip_bom(text: &str) -> &str {
    text.strip_prefix('\u{feff}').unwrap_or(text)
}

// ---------------------------------------------------------------------------
// Reader.

/// Column layout of the quaternion in the input file. Informational only:
/// [`DemoRow::orientation_wxyz`] is always scalar first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QuaternionOrder {
    /// Columns appear as `qw, qx, qy, qz` (scalar first).
    Wxyz,
    /// Columns appear as `qx, qy, qz, qw` (scalar last, ROS style).
    Xyzw,
    /// Any other arrangement.
    Other,
}

/// One sample of a demonstration.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoRow {
    /// 1-based line number in the file, for later messages.
    pub line: usize,
    /// Time in seconds.
    pub t: f64,
    /// Position in metres.
    pub position: [f64; 3],
    /// Unit quaternion, scalar first.
    pub orientation_wxyz: [f64; 4],
    /// Gripper value as written; `None` without a gripper column or for an
    /// empty gripper field.
    pub gripper: Option<f64>,
}

/// A parsed demonstration: at least two samples with strictly increasing
/// times, finite values and unit quaternions.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    /// The samples, in file order.
    pub rows: Vec<DemoRow>,
    /// The file has a `gripper` column.
    pub has_gripper: bool,
    /// The order of the quaternion columns in the header.
    pub quaternion_columns: QuaternionOrder,
}

/// The largest demonstration file read: [`MAX_SAMPLES`] rows of up to 4 KiB
/// (a row of full-precision numbers is about 200 bytes; comments count too).
pub const MAX_DEMO_FILE_BYTES: u64 = MAX_SAMPLES as u64 * 4096;

/// Columns accepted in the header, in the order listed to users.
const ACCEPTED: &str = "t,x,y,z,qw,qx,qy,qz,gripper,segment";
const REQUIRED: &str = "t,x,y,z,qw,qx,qy,qz";

/// A problem with a demonstration CSV. Display is one line,
/// `FILE:LINE: what is wrong; fix: what to do`.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {cause}; fix: check the path and the permissions")]
    Unreadable {
        /// The file's path, as given.
        file: String,
        /// The error of the read.
        cause: io::Error,
    },
    /// The file is larger than any demonstration a program holds.
    #[error("{file}: at least {len} bytes, more than any demonstration a program holds ({MAX_DEMO_FILE_BYTES} bytes for {MAX_SAMPLES} samples); fix: split the recording or decimate it")]
    TooLarge {
        /// The file's path, as given.
        file: String,
        /// Its size in bytes.
        len: u64,
    },
    /// The file is one of teachonce's other files, not a CSV.
    #[error("{file}: this is {what}; fix: {fix}")]
    NotCsv {
        /// The file's path, as given.
        file: String,
        /// What it is instead.
        what: &'static str,
        /// What to pass instead.
        fix: &'static str,
    },
    /// The file is not UTF-8.
    #[error("{file}:{line}:{column}: text is not valid UTF-8; fix: save the file as UTF-8 (plain ASCII is fine)")]
    NotUtf8 {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// 1-based byte column of the first invalid byte.
        column: usize,
    },
    /// No header row: the file is empty or holds only comments.
    #[error("{file}:{line}: no header row (the file is empty or holds only comments); fix: add a header such as `{REQUIRED}` and one line per sample")]
    Empty {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
    },
    /// The first row holds numbers, not column names.
    #[error("{file}:{line}: the first line holds numbers, not column names; fix: add a header line such as `{REQUIRED}` above the data")]
    NoHeader {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
    },
    /// Required columns are missing from the header.
    #[error("{file}:{line}: header: missing column{} {}; fix: add {}; required columns: {REQUIRED}", plural(.columns.len()), .columns.join(","), if .columns.len() == 1 { "it" } else { "them" })]
    MissingColumn {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The missing columns, in the order of the accepted ones.
        columns: Vec<&'static str>,
    },
    /// A column appears twice in the header.
    #[error("{file}:{line}: header: column `{column}` appears twice (fields {first} and {second}); fix: remove or rename one of them")]
    DuplicateColumn {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The column's name.
        column: String,
        /// 1-based field of its first occurrence.
        first: usize,
        /// 1-based field of its second occurrence.
        second: usize,
    },
    /// The header names a column that is not accepted.
    #[error("{file}:{line}: header field {field}: {}; fix: rename or remove it (unknown columns are refused so no data is silently dropped); accepted columns, comma-separated, any order: {ACCEPTED}", describe_unknown(.column))]
    UnknownColumn {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The column's name.
        column: String,
        /// 1-based field in the header.
        field: usize,
    },
    /// A row has a different number of fields than the header.
    #[error("{file}:{line}: {found} field{}, but the header on line {header_line} has {expected} columns; fix: give one value per column (check for missing or extra commas)", plural(*.found))]
    FieldCount {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// Columns in the header.
        expected: usize,
        /// Fields found.
        found: usize,
        /// Line of the header.
        header_line: usize,
    },
    /// A field is not a number.
    #[error("{file}:{line}: column {column}: {} is not a number; fix: write a decimal number such as 0.125 (units: seconds, metres)", describe_text(.text))]
    BadNumber {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The column's name.
        column: String,
        /// The field as written.
        text: String,
    },
    /// A field is infinite or NaN.
    #[error("{file}:{line}: column {column}: `{text}` is not a finite number; fix: replace it with a measured value or remove the sample")]
    NonFinite {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The column's name.
        column: String,
        /// The field as written.
        text: String,
    },
    /// A row's quaternion is zero.
    #[error("{file}:{line}: columns {columns}: quaternion is zero; fix: fill in the orientation (identity is qw=1, qx=qy=qz=0)")]
    ZeroQuaternion {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The quaternion's columns, as in the header.
        columns: String,
    },
    /// A row's quaternion is not of unit norm.
    #[error("{file}:{line}: columns {columns}: quaternion norm {} is not 1 (±{UNIT_TOLERANCE:e}); fix: normalise the quaternion or check the column order", fmt_computed(*.norm))]
    NonUnitQuaternion {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The quaternion's columns, as in the header.
        columns: String,
        /// The norm found.
        norm: f64,
    },
    /// A row's time is earlier than the previous row's.
    #[error("{file}:{line}: column t: time {t} s is earlier than {prev_t} s on line {prev_line}; fix: sort the samples by time (times must strictly increase)")]
    NotIncreasing {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The row's time, seconds.
        t: f64,
        /// Line of the previous row.
        prev_line: usize,
        /// The previous row's time, seconds.
        prev_t: f64,
    },
    /// A row's time equals the previous row's.
    #[error("{file}:{line}: column t: time {t} s is the same as on line {prev_line}; fix: remove the duplicate sample (times must strictly increase)")]
    DuplicateTime {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The row's time, seconds.
        t: f64,
        /// Line of the previous row.
        prev_line: usize,
    },
    /// Fewer than 2 samples after the header.
    #[error("{file}:{line}: only {found} sample{} after the header; fix: a demonstration needs at least 2 samples", plural(*.found))]
    TooFewSamples {
        /// The file's path, as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// Samples found.
        found: usize,
    },
}

fn plural(n: usize) -> &'static str {
    if n == 1 {
        ""
    } else {
        "s"
    }
}

fn describe_unknown(column: &str) -> String {
    if column.is_empty() {
        "empty column name (a doubled or trailing comma?)".to_string()
    } else {
        format!("unknown column `{column}`")
    }
}

fn describe_text(text: &str) -> String {
    if text.is_empty() {
        "empty field".to_string()
    } else {
        format!("`{text}`")
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Col {
    T,
    X,
    Y,
    Z,
    Qw,
    Qx,
    Qy,
    Qz,
    Gripper,
    Segment,
}

impl Col {
    const ALL: [Col; 10] = [
        Col::T,
        Col::X,
        Col::Y,
        Col::Z,
        Col::Qw,
        Col::Qx,
        Col::Qy,
        Col::Qz,
        Col::Gripper,
        Col::Segment,
    ];
    const REQUIRED: [Col; 8] = [
        Col::T,
        Col::X,
        Col::Y,
        Col::Z,
        Col::Qw,
        Col::Qx,
        Col::Qy,
        Col::Qz,
    ];

    fn name(self) -> &'static str {
        match self {
            Col::T => "t",
            Col::X => "x",
            Col::Y => "y",
            Col::Z => "z",
            Col::Qw => "qw",
            Col::Qx => "qx",
            Col::Qy => "qy",
            Col::Qz => "qz",
            Col::Gripper => "gripper",
            Col::Segment => "segment",
        }
    }

    fn from_name(s: &str) -> Option<Col> {
        Col::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(s))
    }
}

/// Where each column sits in a data line.
struct Header {
    line: usize,
    /// Column of each field, in file order.
    fields: Vec<Col>,
    /// Display of the quaternion columns in file order, for messages.
    quaternion_names: String,
    order: QuaternionOrder,
    has_gripper: bool,
}

/// Reads and validates a demonstration CSV; messages name `path` as given.
pub fn read_demo(path: &Path) -> Result<Demo, InputError> {
    let file = path.display().to_string();
    let unreadable = |cause| InputError::Unreadable {
        file: file.clone(),
        cause,
    };
    // Memory is bounded by what a program can hold, not by the file.
    let bytes = match read_bounded(path, MAX_DEMO_FILE_BYTES) {
        Ok(bytes) => bytes,
        Err(ReadError::TooLarge { len }) => return Err(InputError::TooLarge { file, len }),
        Err(ReadError::Io(cause)) => return Err(unreadable(cause)),
    };
    if let Some((what, fix)) = foreign_kind(&bytes) {
        return Err(InputError::NotCsv { file, what, fix });
    }
    match text_of(bytes) {
        Ok(text) => parse_demo(&file, &text),
        Err(TextError::Io(cause)) => Err(InputError::Unreadable { file, cause }),
        Err(TextError::TooLarge { len }) => Err(InputError::TooLarge { file, len }),
        Err(TextError::NotUtf8 { line, column }) => Err(InputError::NotUtf8 { file, line, column }),
    }
}

/// Parses demonstration CSV text; `name` stands for the file in messages.
pub fn parse_demo(name: &str, text: &str) -> Result<Demo, InputError> {
    let file = || name.to_string();
    let mut lines = strip_bom(text)
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| {
            let l = l.trim();
            !l.is_empty() && !l.starts_with('#')
        });

    let Some((header_line, header_text)) = lines.next() else {
        return Err(InputError::Empty {
            file: file(),
            line: text.lines().count().max(1),
        });
    };
    let header = parse_header(name, header_line, header_text)?;

    let mut rows: Vec<DemoRow> = Vec::new();
    let mut last_line = header_line;
    for (line, l) in lines {
        last_line = line;
        let row = parse_row(name, &header, line, l)?;
        if let Some(prev) = rows.last() {
            if row.t == prev.t {
                return Err(InputError::DuplicateTime {
                    file: file(),
                    line,
                    t: row.t,
                    prev_line: prev.line,
                });
            }
            if row.t < prev.t {
                return Err(InputError::NotIncreasing {
                    file: file(),
                    line,
                    t: row.t,
                    prev_line: prev.line,
                    prev_t: prev.t,
                });
            }
        }
        rows.push(row);
    }

    if rows.len() < 2 {
        return Err(InputError::TooFewSamples {
            file: file(),
            line: last_line,
            found: rows.len(),
        });
    }
    Ok(Demo {
        rows,
        has_gripper: header.has_gripper,
        quaternion_columns: header.order,
    })
}

fn parse_header(name: &str, line: usize, text: &str) -> Result<Header, InputError> {
    let file = || name.to_string();
    let raw: Vec<&str> = text.split(',').map(str::trim).collect();

    // A header made of numbers means the header row was forgotten; saying so
    // beats "unknown column `0.0`".
    if raw.iter().all(|f| f.parse::<f64>().is_ok()) {
        return Err(InputError::NoHeader { file: file(), line });
    }

    // Position of each known column (0-based field index).
    let mut index: [Option<usize>; Col::ALL.len()] = [None; Col::ALL.len()];
    let mut fields = Vec::with_capacity(raw.len());
    for (i, f) in raw.iter().enumerate() {
        let Some(col) = Col::from_name(f) else {
            return Err(InputError::UnknownColumn {
                file: file(),
                line,
                column: (*f).to_string(),
                field: i + 1,
            });
        };
        let slot = &mut index[col as usize];
        if let Some(first) = *slot {
            return Err(InputError::DuplicateColumn {
                file: file(),
                line,
                column: col.name().to_string(),
                first: first + 1,
                second: i + 1,
            });
        }
        *slot = Some(i);
        fields.push(col);
    }

    let missing: Vec<&'static str> = Col::REQUIRED
        .into_iter()
        .filter(|c| index[*c as usize].is_none())
        .map(Col::name)
        .collect();
    if !missing.is_empty() {
        return Err(InputError::MissingColumn {
            file: file(),
            line,
            columns: missing,
        });
    }

    let quaternion_names = fields
        .iter()
        .filter(|c| matches!(c, Col::Qw | Col::Qx | Col::Qy | Col::Qz))
        .map(|c| c.name())
        .collect::<Vec<_>>()
        .join(",");
    let order = match quaternion_names.as_str() {
        "qw,qx,qy,qz" => QuaternionOrder::Wxyz,
        "qx,qy,qz,qw" => QuaternionOrder::Xyzw,
        _ => QuaternionOrder::Other,
    };
    Ok(Header {
        line,
        fields,
        quaternion_names,
        order,
        has_gripper: index[Col::Gripper as usize].is_some(),
    })
}

fn parse_row(name: &str, header: &Header, line: usize, text: &str) -> Result<DemoRow, InputError> {
    let file = || name.to_string();
    let raw: Vec<&str> = text.split(',').map(str::trim).collect();
    if raw.len() != header.fields.len() {
        return Err(InputError::FieldCount {
            file: file(),
            line,
            expected: header.fields.len(),
            found: raw.len(),
            header_line: header.line,
        });
    }

    let mut v = [0.0f64; Col::ALL.len()];
    let mut gripper = None;
    for (col, f) in header.fields.iter().zip(&raw) {
        match col {
            // Kept only so adapt output can be read back; its value is unused.
            Col::Segment => continue,
            Col::Gripper if f.is_empty() => continue,
            _ => {}
        }
        let value: f64 = f.parse().map_err(|_| InputError::BadNumber {
            file: file(),
            line,
            column: col.name().to_string(),
            text: (*f).to_string(),
        })?;
        if !value.is_finite() {
            return Err(InputError::NonFinite {
                file: file(),
                line,
                column: col.name().to_string(),
                text: (*f).to_string(),
            });
        }
        if *col == Col::Gripper {
            gripper = Some(value);
        }
        v[*col as usize] = value;
    }

    let q = [
        v[Col::Qw as usize],
        v[Col::Qx as usize],
        v[Col::Qy as usize],
        v[Col::Qz as usize],
    ];
    validate_quaternion(&q).map_err(|p| {
        let columns = header.quaternion_names.clone();
        match p {
            QuaternionProblem::Zero => InputError::ZeroQuaternion {
                file: file(),
                line,
                columns,
            },
            QuaternionProblem::NotUnit { norm } => InputError::NonUnitQuaternion {
                file: file(),
                line,
                columns,
                norm,
            },
        }
    })?;

    Ok(DemoRow {
        line,
        t: v[Col::T as usize],
        position: [v[Col::X as usize], v[Col::Y as usize], v[Col::Z as usize]],
        orientation_wxyz: q,
        gripper,
    })
}

// ---------------------------------------------------------------------------
// Writers.

/// One row of a pose CSV: time, position, orientation `(w, x, y, z)`, gripper, segment.
pub(crate) struct PoseCsvRow<T> {
    pub(crate) t: T,
    pub(crate) position: [T; 3],
    pub(crate) orientation_wxyz: [T; 4],
    pub(crate) gripper: Option<T>,
    pub(crate) segment: Option<u32>,
}

/// Rows as CSV `t,x,y,z,qw,qx,qy,qz[,gripper][,segment]`. Every number is printed
/// with `{}`, the shortest text that parses back to the same bits, so no precision
/// is lost; a row without a gripper value gets an empty `gripper` field (read back
/// as `None`).
pub(crate) fn pose_csv<T: std::fmt::Display>(
    rows: impl ExactSizeIterator<Item = PoseCsvRow<T>>,
    with_gripper: bool,
    with_segment: bool,
) -> String {
    // Roughly 10 fields of ~10 characters each.
    let mut s = String::with_capacity(64 + rows.len() * 100);
    s.push_str("t,x,y,z,qw,qx,qy,qz");
    if with_gripper {
        s.push_str(",gripper");
    }
    if with_segment {
        s.push_str(",segment");
    }
    s.push('\n');
    for r in rows {
        // Writing to a String cannot fail.
        let _ = write!(s, "{}", r.t);
        for v in r.position.iter().chain(&r.orientation_wxyz) {
            let _ = write!(s, ",{v}");
        }
        if with_gripper {
            s.push(',');
            if let Some(g) = r.gripper {
                let _ = write!(s, "{g}");
            }
        }
        if let (true, Some(k)) = (with_segment, r.segment) {
            let _ = write!(s, ",{k}");
        }
        s.push('\n');
    }
    s
}

/// Formats a demonstration as CSV (`t,x,y,z,qw,qx,qy,qz[,gripper]`) that
/// [`parse_demo`] reads back to identical rows.
pub fn format_demo(demo: &Demo) -> String {
    pose_csv(
        demo.rows.iter().map(|r| PoseCsvRow {
            t: r.t,
            position: r.position,
            orientation_wxyz: r.orientation_wxyz,
            gripper: r.gripper,
            segment: None,
        }),
        demo.has_gripper,
        false,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::format::adapted_csv::{format_trajectory, write_trajectory, OutRow};

    const GOOD: &str = "\
# a comment
t,x,y,z,qw,qx,qy,qz,gripper

0.0,0.4,0.0,0.3,1,0,0,0,0
# mid-file comment
0.1,0.41,0.01,0.29,0.6,0.8,0,0,1
";

    fn err(text: &str) -> InputError {
        parse_demo("demo.csv", text).unwrap_err()
    }

    fn msg(text: &str) -> String {
        let m = err(text).to_string();
        assert!(!m.contains('\n'), "message must be one line: {m}");
        assert!(
            m.starts_with("demo.csv:"),
            "message must name the file: {m}"
        );
        assert!(m.contains("; fix: "), "message must give a fix: {m}");
        m
    }

    #[test]
    fn parses_good_file_with_comments_and_blanks() {
        let d = parse_demo("demo.csv", GOOD).unwrap();
        assert!(d.has_gripper);
        assert_eq!(d.quaternion_columns, QuaternionOrder::Wxyz);
        assert_eq!(d.rows.len(), 2);
        assert_eq!(
            d.rows[0],
            DemoRow {
                line: 4,
                t: 0.0,
                position: [0.4, 0.0, 0.3],
                orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
                gripper: Some(0.0),
            }
        );
        assert_eq!(d.rows[1].line, 6);
        assert_eq!(d.rows[1].orientation_wxyz, [0.6, 0.8, 0.0, 0.0]);
        assert_eq!(d.rows[1].gripper, Some(1.0));
    }

    #[test]
    fn any_column_order_scalar_last_and_case_and_spaces() {
        let text = "QX, qy ,qz,qw,Z,y,x,T\r\n0,0,0,1,3,2,1,0\r\n0,0,1,0,6,5,4,1\r\n";
        let d = parse_demo("d", text).unwrap();
        assert!(!d.has_gripper);
        assert_eq!(d.quaternion_columns, QuaternionOrder::Xyzw);
        assert_eq!(d.rows[0].position, [1.0, 2.0, 3.0]);
        assert_eq!(d.rows[0].orientation_wxyz, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(d.rows[1].orientation_wxyz, [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(d.rows[1].gripper, None);
    }

    #[test]
    fn mixed_quaternion_order_is_other() {
        let text = "t,qx,qw,qy,qz,x,y,z\n0,0,1,0,0,0,0,0\n1,0,1,0,0,0,0,0\n";
        let d = parse_demo("d", text).unwrap();
        assert_eq!(d.quaternion_columns, QuaternionOrder::Other);
        assert_eq!(d.rows[0].orientation_wxyz, [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn bom_is_ignored() {
        let text = format!("\u{feff}{GOOD}");
        assert_eq!(parse_demo("d", &text).unwrap().rows.len(), 2);
    }

    #[test]
    fn segment_column_is_accepted_and_ignored() {
        let text = "t,x,y,z,qw,qx,qy,qz,segment\n0,0,0,0,1,0,0,0,0\n1,0,0,0,1,0,0,0,whatever\n";
        let d = parse_demo("d", text).unwrap();
        assert_eq!(d.rows.len(), 2);
    }

    #[test]
    fn empty_file() {
        for text in ["", "\n\n", "# only a comment\n\n# another\n"] {
            let m = msg(text);
            assert!(matches!(err(text), InputError::Empty { .. }), "{m}");
            assert!(m.contains("no header row"), "{m}");
        }
        assert!(msg("# a\n# b\n# c\n").starts_with("demo.csv:3:"));
    }

    #[test]
    fn header_forgotten() {
        let text = "0,0,0,0,1,0,0,0\n1,0,0,0,1,0,0,0\n";
        let m = msg(text);
        assert!(
            matches!(err(text), InputError::NoHeader { line: 1, .. }),
            "{m}"
        );
        assert!(m.contains("numbers, not column names"), "{m}");
    }

    #[test]
    fn missing_columns_are_named() {
        let text = "t,x,y,z,qw\n0,0,0,0,1\n";
        let m = msg(text);
        assert_eq!(
            m,
            "demo.csv:1: header: missing columns qx,qy,qz; fix: add them; required columns: t,x,y,z,qw,qx,qy,qz"
        );
        let m = msg("t,x,y,qw,qx,qy,qz\n");
        assert!(m.contains("missing column z; fix: add it;"), "{m}");
    }

    #[test]
    fn duplicate_column() {
        let m = msg("t,x,y,z,qw,qx,qy,qz,X\n");
        assert_eq!(
            m,
            "demo.csv:1: header: column `x` appears twice (fields 2 and 9); fix: remove or rename one of them"
        );
    }

    #[test]
    fn unknown_column_lists_accepted() {
        let m = msg("# c\nt,x,y,z,qw,qx,qy,qz,force\n");
        assert!(
            m.starts_with("demo.csv:2: header field 9: unknown column `force`;"),
            "{m}"
        );
        assert!(m.contains("t,x,y,z,qw,qx,qy,qz,gripper,segment"), "{m}");
        let m = msg("t;x;y;z;qw;qx;qy;qz\n");
        assert!(m.contains("unknown column `t;x;y;z;qw;qx;qy;qz`"), "{m}");
        assert!(m.contains("comma-separated"), "{m}");
        let m = msg("t,x,y,z,qw,qx,qy,qz,\n");
        assert!(m.contains("field 9: empty column name"), "{m}");
    }

    #[test]
    fn wrong_field_count() {
        let text = "t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n1,0,0,0,1,0,0\n";
        let m = msg(text);
        assert_eq!(
            m,
            "demo.csv:3: 7 fields, but the header on line 1 has 8 columns; fix: give one value per column (check for missing or extra commas)"
        );
        assert!(msg("t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0,\n").contains("9 fields"));
    }

    #[test]
    fn unparsable_number_is_quoted() {
        let text = "t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n1,0,0.3m,0,1,0,0,0\n";
        let m = msg(text);
        assert!(
            m.starts_with("demo.csv:3: column y: `0.3m` is not a number;"),
            "{m}"
        );
        let m = msg("t,x,y,z,qw,qx,qy,qz\n0,,0,0,1,0,0,0\n");
        assert!(m.contains("column x: empty field is not a number"), "{m}");
    }

    #[test]
    fn non_finite_values() {
        for bad in ["NaN", "inf", "-infinity", "1e999"] {
            let text = format!("t,x,y,z,qw,qx,qy,qz\n0,0,0,{bad},1,0,0,0\n");
            let m = msg(&text);
            assert!(matches!(err(&text), InputError::NonFinite { .. }), "{m}");
            assert!(
                m.contains(&format!("column z: `{bad}` is not a finite number")),
                "{m}"
            );
        }
        let m = msg("t,x,y,z,qw,qx,qy,qz,gripper\n0,0,0,0,1,0,0,0,nan\n");
        assert!(m.contains("column gripper"), "{m}");
    }

    #[test]
    fn zero_quaternion() {
        let text = "t,x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,0,0\n";
        let m = msg(text);
        assert_eq!(
            m,
            "demo.csv:2: columns qx,qy,qz,qw: quaternion is zero; fix: fill in the orientation (identity is qw=1, qx=qy=qz=0)"
        );
    }

    #[test]
    fn non_unit_quaternion() {
        let text = "t,x,y,z,qw,qx,qy,qz\n0,0,0,0,0.61,0,0,0\n";
        assert_eq!(
            msg(text),
            "demo.csv:2: columns qw,qx,qy,qz: quaternion norm 0.61 is not 1 (±1e-3); fix: normalise the quaternion or check the column order"
        );
        // Just inside and just outside the tolerance.
        assert!(parse_demo(
            "d",
            "t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1.0009,0,0,0\n1,0,0,0,0.9991,0,0,0\n"
        )
        .is_ok());
        let m = msg("t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1.0015,0,0,0\n");
        assert!(m.contains("norm 1.0015 is not 1"), "{m}");
    }

    #[test]
    fn duplicate_time() {
        let text = "t,x,y,z,qw,qx,qy,qz\n0.5,0,0,0,1,0,0,0\n# c\n0.5,0,0,0,1,0,0,0\n";
        assert_eq!(
            msg(text),
            "demo.csv:4: column t: time 0.5 s is the same as on line 2; fix: remove the duplicate sample (times must strictly increase)"
        );
    }

    #[test]
    fn decreasing_time() {
        let text = "t,x,y,z,qw,qx,qy,qz\n0.5,0,0,0,1,0,0,0\n0.25,0,0,0,1,0,0,0\n";
        assert_eq!(
            msg(text),
            "demo.csv:3: column t: time 0.25 s is earlier than 0.5 s on line 2; fix: sort the samples by time (times must strictly increase)"
        );
    }

    #[test]
    fn too_few_samples() {
        let m = msg("t,x,y,z,qw,qx,qy,qz\n");
        assert_eq!(
            m,
            "demo.csv:1: only 0 samples after the header; fix: a demonstration needs at least 2 samples"
        );
        let m = msg("t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n# end\n");
        assert!(m.starts_with("demo.csv:2: only 1 sample after"), "{m}");
    }

    #[test]
    fn read_demo_from_file_and_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("demo.csv");
        std::fs::write(&p, GOOD).unwrap();
        assert_eq!(read_demo(&p).unwrap().rows.len(), 2);

        let missing = dir.path().join("nope.csv");
        let e = read_demo(&missing).unwrap_err();
        assert!(matches!(e, InputError::Unreadable { .. }));
        let m = e.to_string();
        assert!(
            m.contains("nope.csv: cannot read:") && m.contains("; fix: "),
            "{m}"
        );

        let bad = dir.path().join("bad.csv");
        std::fs::write(&bad, b"t,x,y,z,qw,qx,qy,qz\n0,0,\xff0,0,1,0,0,0\n").unwrap();
        let m = read_demo(&bad).unwrap_err().to_string();
        assert!(m.contains("bad.csv:2:5: text is not valid UTF-8"), "{m}");

        std::fs::write(
            &bad,
            "t,x,y,z,qw,qx,qy,qz\n1,0,0,0,1,0,0,0\n0,0,0,0,1,0,0,0\n",
        )
        .unwrap();
        let m = read_demo(&bad).unwrap_err().to_string();
        assert!(
            m.starts_with(&format!("{}:3: column t", bad.display())),
            "{m}"
        );
    }

    #[test]
    fn fmt_computed_is_short() {
        assert_eq!(fmt_computed(0.61), "0.61");
        assert_eq!(fmt_computed(0.6100000000000001), "0.61");
        assert_eq!(fmt_computed(2.0), "2");
        assert_eq!(fmt_computed(1e-7), "1.00e-7");
        assert_eq!(fmt_computed(f64::INFINITY), "inf");
    }

    fn row(t: f32, gripper: Option<f32>, segment: u32) -> OutRow {
        OutRow {
            t,
            position: [0.5, -0.25, 1.0e-3],
            orientation_wxyz: [1.0, 0.0, -0.0, 0.0],
            gripper,
            segment,
        }
    }

    #[test]
    fn format_without_gripper() {
        let s = format_trajectory(&[row(0.0, None, 0), row(0.1, None, 1)]);
        assert_eq!(
            s,
            "t,x,y,z,qw,qx,qy,qz,segment\n0,0.5,-0.25,0.001,1,0,-0,0,0\n0.1,0.5,-0.25,0.001,1,0,-0,0,1\n"
        );
    }

    #[test]
    fn format_with_partial_gripper_leaves_field_empty() {
        let s = format_trajectory(&[row(0.0, Some(1.0), 0), row(0.1, None, 0)]);
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines[0], "t,x,y,z,qw,qx,qy,qz,gripper,segment");
        assert_eq!(lines[1], "0,0.5,-0.25,0.001,1,0,-0,0,1,0");
        assert_eq!(lines[2], "0.1,0.5,-0.25,0.001,1,0,-0,0,,0");
    }

    #[test]
    fn format_empty_is_header_only() {
        assert_eq!(format_trajectory(&[]), "t,x,y,z,qw,qx,qy,qz,segment\n");
    }

    /// Deterministic xorshift so the test needs no extra dependency.
    fn next(state: &mut u64) -> u64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        *state
    }

    #[test]
    fn f32_text_round_trips_bit_exactly() {
        let mut special = vec![
            0.0f32,
            -0.0,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            f32::from_bits(1), // smallest subnormal
            -f32::from_bits(1),
            f32::from_bits(0x007f_ffff), // largest subnormal
            f32::MAX,
            f32::MIN,
            f32::EPSILON,
            0.1,
            1.0 / 3.0,
        ];
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        while special.len() < 9 * 400 {
            let v = f32::from_bits(next(&mut state) as u32);
            if v.is_finite() {
                special.push(v);
            }
            // Force a share of subnormals: random bits rarely produce them.
            let sub = f32::from_bits((next(&mut state) as u32) & 0x807f_ffff);
            special.push(sub);
        }
        let rows: Vec<OutRow> = special
            .chunks_exact(9)
            .enumerate()
            .map(|(i, c)| OutRow {
                t: c[0],
                position: [c[1], c[2], c[3]],
                orientation_wxyz: [c[4], c[5], c[6], c[7]],
                gripper: Some(c[8]),
                segment: i as u32,
            })
            .collect();
        let text = format_trajectory(&rows);
        for (r, line) in rows.iter().zip(text.lines().skip(1)) {
            let parsed: Vec<f32> = line
                .split(',')
                .take(9)
                .map(|f| f.parse::<f32>().unwrap())
                .collect();
            let orig = [
                r.t,
                r.position[0],
                r.position[1],
                r.position[2],
                r.orientation_wxyz[0],
                r.orientation_wxyz[1],
                r.orientation_wxyz[2],
                r.orientation_wxyz[3],
                r.gripper.unwrap(),
            ];
            for (p, o) in parsed.iter().zip(orig) {
                assert_eq!(p.to_bits(), o.to_bits(), "{o:e} written as {line}");
            }
            assert_eq!(line.rsplit(',').next().unwrap(), r.segment.to_string());
        }
    }

    #[test]
    fn adapt_output_reads_back_as_demo() {
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let rows: Vec<OutRow> = (0..5)
            .map(|i| OutRow {
                t: i as f32 * 0.01,
                position: [0.4 + i as f32 * 1e-3, -0.1, 0.3],
                orientation_wxyz: [h, 0.0, h, 0.0],
                gripper: if i == 2 { None } else { Some(0.5) },
                segment: i / 2,
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("adapted.csv");
        write_trajectory(&p, &rows).unwrap();
        let d = read_demo(&p).unwrap();
        assert!(d.has_gripper);
        assert_eq!(d.rows.len(), rows.len());
        for (a, b) in d.rows.iter().zip(&rows) {
            assert_eq!(a.t as f32, b.t);
            assert_eq!(a.position.map(|v| v as f32), b.position);
            assert_eq!(a.orientation_wxyz.map(|v| v as f32), b.orientation_wxyz);
            assert_eq!(a.gripper.map(|v| v as f32), b.gripper);
        }
    }

    #[test]
    fn write_trajectory_refuses_non_finite_and_keeps_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("adapted.csv");
        std::fs::write(&p, "old").unwrap();
        let mut bad = row(0.0, Some(f32::NAN), 3);
        let e = write_trajectory(&p, &[row(0.0, None, 0), bad]).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        let m = e.to_string();
        assert!(
            m.contains("adapted.csv: trajectory row 2 (segment 3): gripper is NaN"),
            "{m}"
        );
        bad.gripper = None;
        bad.position[1] = f32::INFINITY;
        let m = write_trajectory(&p, &[bad]).unwrap_err().to_string();
        assert!(m.contains("row 1 (segment 3): y is inf"), "{m}");
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
    }
}
