//! The one error type of the commands: one line that says what went wrong, where
//! (file, line or field) and the fix.

use std::path::Path;

/// A one-line, user-facing error: what, where (file, line or field) and the fix.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct CliError(pub String);

impl CliError {
    /// Wraps any displayable error (the file modules already say file, line and fix).
    pub fn from_display(e: impl std::fmt::Display) -> Self {
        CliError(e.to_string())
    }
}

/// Result of a command.
pub type CliResult<T> = Result<T, CliError>;

/// `write_atomic` errors already name the file, the failed step and the fix.
pub fn write_error(path: &Path, e: &std::io::Error) -> CliError {
    let text = e.to_string();
    if text.contains("fix:") {
        CliError(text)
    } else {
        CliError(format!(
            "{}: cannot write: {text}; fix: check that the directory exists and is writable",
            path.display()
        ))
    }
}
