//! Atomic file replacement: readers see either the old file or the complete
//! new one, never a partial write (a crash or a full disk mid-write leaves the
//! old file untouched).

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Distinguishes temp files of concurrent writes from one process.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// How many temp names to try before giving up (only collides if stale temp
/// files with our exact pid and counter exist).
const TEMP_ATTEMPTS: u32 = 16;

/// Writes `bytes` to `path` atomically.
///
/// The data go to a temporary file `.NAME.PID.N.tmp` in the same directory
/// (same file system, so the rename is atomic), which is fsynced and then
/// renamed over `path`. On any error the temporary file is removed and `path`
/// is left as it was. The directory is fsynced afterwards on Unix (best
/// effort: some file systems refuse it, and the data are already in place).
///
/// The new file gets default permissions, like [`std::fs::write`]; if `path`
/// is a symlink, the link itself is replaced.
///
/// Errors keep their [`io::ErrorKind`] and carry a one-line message naming
/// the file, the failed step and a fix.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let Some(file_name) = path.file_name() else {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "{}: not a file path (it has no file name); fix: give a path such as out/program.bin",
                path.display()
            ),
        ));
    };
    let dir = match path.parent() {
        // A bare file name has parent "": it lives in the current directory.
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };

    let (tmp_path, mut file) = create_temp(&dir, file_name)
        .map_err(|e| annotate(e, path, "cannot create a temporary file next to it"))?;

    let result = file
        .write_all(bytes)
        .map_err(|e| annotate(e, path, "cannot write"))
        .and_then(|()| {
            file.sync_all()
                .map_err(|e| annotate(e, path, "cannot flush to disk"))
        })
        .and_then(|()| {
            // Close before renaming: required on Windows, harmless elsewhere.
            drop(file);
            fs::rename(&tmp_path, path).map_err(|e| annotate(e, path, "cannot replace"))
        });

    match result {
        Ok(()) => {
            sync_dir(&dir);
            Ok(())
        }
        Err(e) => {
            // Ignore a failure here: the original error is the one to report.
            let _ = fs::remove_file(&tmp_path);
            Err(e)
        }
    }
}

/// Creates a fresh temp file with `create_new`, so an existing file is never
/// truncated or shared.
fn create_temp(dir: &Path, file_name: &std::ffi::OsStr) -> io::Result<(PathBuf, File)> {
    let pid = std::process::id();
    let mut last_err = None;
    for _ in 0..TEMP_ATTEMPTS {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut name = std::ffi::OsString::from(".");
        name.push(file_name);
        name.push(format!(".{pid}.{n}.tmp"));
        let tmp = dir.join(name);
        match OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last_err = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last_err.unwrap_or_else(|| io::Error::other("no free temporary file name")))
}

#[cfg(unix)]
fn sync_dir(dir: &Path) {
    // Makes the rename itself durable; failure is not an error (see above).
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

#[cfg(not(unix))]
fn sync_dir(_dir: &Path) {}

/// One-line message `PATH: STEP: CAUSE; fix: HINT`, keeping the error kind so
/// callers can still match on it.
fn annotate(e: io::Error, path: &Path, step: &str) -> io::Error {
    let fix = match e.kind() {
        io::ErrorKind::NotFound => "create the directory first or check the path",
        io::ErrorKind::PermissionDenied => "choose a writable location or fix the permissions",
        io::ErrorKind::IsADirectory => "give a file name, not a directory",
        _ => "check the path, free disk space and permissions",
    };
    io::Error::new(
        e.kind(),
        format!("{}: {step}: {e}; fix: {fix}", path.display()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_new_file_without_leftovers() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.csv");
        write_atomic(&p, b"hello").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"hello");
        assert_eq!(entries(dir.path()), vec!["out.csv".to_string()]);
    }

    #[test]
    fn replaces_existing_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.csv");
        fs::write(&p, b"old content that is longer").unwrap();
        write_atomic(&p, b"new").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"new");
        assert_eq!(entries(dir.path()), vec!["out.csv".to_string()]);
    }

    #[test]
    fn writes_empty_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("empty");
        write_atomic(&p, b"").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"");
    }

    #[test]
    fn missing_directory_is_one_line_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("no_such_dir").join("out.csv");
        let e = write_atomic(&p, b"x").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::NotFound);
        let msg = e.to_string();
        assert!(msg.contains("out.csv"), "{msg}");
        assert!(msg.contains("fix: create the directory"), "{msg}");
        assert!(!msg.contains('\n'));
        assert_eq!(entries(dir.path()), Vec::<String>::new());
    }

    #[test]
    fn target_is_directory_leaves_no_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("sub");
        fs::create_dir(&target).unwrap();
        fs::write(target.join("keep"), b"k").unwrap();
        let e = write_atomic(&target, b"x").unwrap_err();
        assert!(e.to_string().contains("cannot replace"), "{e}");
        // Only the directory itself remains: the temp file was removed.
        assert_eq!(entries(dir.path()), vec!["sub".to_string()]);
        assert_eq!(fs::read(target.join("keep")).unwrap(), b"k");
    }

    #[test]
    fn path_without_file_name_is_refused() {
        let e = write_atomic(Path::new("/"), b"x").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(e.to_string().contains("no file name"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn read_only_directory_is_refused_and_old_file_kept() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.csv");
        fs::write(&p, b"old").unwrap();
        fs::set_permissions(dir.path(), fs::Permissions::from_mode(0o555)).unwrap();
        let r = write_atomic(&p, b"new");
        fs::set_permissions(dir.path(), fs::Permissions::from_mode(0o755)).unwrap();
        // Root ignores directory permissions; only check the refusal otherwise.
        if let Err(e) = r {
            assert_eq!(e.kind(), io::ErrorKind::PermissionDenied);
            assert_eq!(fs::read(&p).unwrap(), b"old");
            assert_eq!(entries(dir.path()), vec!["out.csv".to_string()]);
        } else {
            assert_eq!(fs::read(&p).unwrap(), b"new");
        }
    }
}
