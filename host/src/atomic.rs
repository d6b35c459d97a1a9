//! Atomic file replacement: readers see either the old file or the complete
//! new one, never a partial write (a crash or a full disk mid-write leaves the
//! old file untouched).

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically.
///
/// The data go to a [`tempfile::NamedTempFile`] `.NAME.XXXXXX.tmp` in the same
/// directory (same file system, so the rename is atomic), which is fsynced and
/// then persisted (renamed) over `path`. On any error the temporary file is
/// removed and `path` is left as it was. The directory is fsynced afterwards on
/// Unix (best effort: some file systems refuse it, and the data are already in
/// place).
///
/// The new file gets default permissions (0o666 less the umask), like
/// [`std::fs::write`]; if `path` is a symlink, the link itself is replaced.
///
/// Errors keep their [`io::ErrorKind`] and carry a one-line message naming
/// the file, the failed step and a fix.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    // Replacing a FIFO or a device node by a regular file would break whatever
    // uses it (`-o /dev/null` as root); refuse instead.
    if let Ok(meta) = fs::metadata(path) {
        if !meta.is_file() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "{}: not a regular file (a directory, FIFO or device): teachonce replaces its outputs whole; fix: name a regular file",
                    path.display()
                ),
            ));
        }
    }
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
    let mut prefix = std::ffi::OsString::from(".");
    prefix.push(file_name);
    prefix.push(".");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(fs::Permissions::from_mode(0o666));
    }
    // Dropping the temporary file on an error below removes it.
    let mut file = builder
        .tempfile_in(&dir)
        .map_err(|e| annotate(e, path, "cannot create a temporary file next to it"))?;
    file.write_all(bytes)
        .map_err(|e| annotate(e, path, "cannot write"))?;
    file.as_file()
        .sync_all()
        .map_err(|e| annotate(e, path, "cannot flush to disk"))?;
    file.persist(path)
        .map_err(|e| annotate(e.error, path, "cannot replace"))?;
    sync_dir(&dir);
    Ok(())
}

/// Refuses an output path that names one of the inputs (the same file, through
/// any path or hard link): the atomic replacement would destroy the input.
pub fn check_output(output: &Path, inputs: &[&Path]) -> io::Result<()> {
    let Ok(out) = fs::metadata(output) else {
        return Ok(()); // A new file cannot be an input.
    };
    for input in inputs {
        if fs::metadata(input).is_ok_and(|i| same_file(&i, &out)) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "{}: the output is also an input ({}); writing it would destroy the input; fix: choose another output path",
                    output.display(),
                    input.display()
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(unix)]
fn same_file(a: &fs::Metadata, b: &fs::Metadata) -> bool {
    use std::os::unix::fs::MetadataExt;
    a.dev() == b.dev() && a.ino() == b.ino()
}

#[cfg(not(unix))]
fn same_file(a: &fs::Metadata, b: &fs::Metadata) -> bool {
    a.len() == b.len() && a.modified().ok() == b.modified().ok()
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
    fn refuses_non_regular_targets_and_leaves_them() {
        let dir = tempfile::tempdir().unwrap();
        let e = write_atomic(dir.path(), b"x").unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let e = write_atomic(Path::new("/dev/null"), b"x").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(
            e.to_string().starts_with("/dev/null: not a regular file"),
            "{e}"
        );
        #[cfg(unix)]
        {
            use std::os::unix::fs::FileTypeExt;
            let fifo = dir.path().join("fifo");
            let made = std::process::Command::new("mkfifo").arg(&fifo).status();
            if made.is_ok_and(|s| s.success()) {
                assert!(write_atomic(&fifo, b"x").is_err());
                assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
            }
        }
    }

    #[test]
    fn an_output_naming_an_input_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("demo.csv");
        fs::write(&input, b"t\n").unwrap();
        let other = dir.path().join("sub");
        fs::create_dir(&other).unwrap();
        let same = other.join("..").join("demo.csv");
        let e = check_output(&same, &[Path::new("x"), &input]).unwrap_err();
        assert!(e.to_string().contains("the output is also an input"), "{e}");
        let linked = dir.path().join("hard.csv");
        fs::hard_link(&input, &linked).unwrap();
        assert!(check_output(&linked, &[&input]).is_err());
        assert!(check_output(&dir.path().join("new.csv"), &[&input]).is_ok());
        assert_eq!(fs::read(&input).unwrap(), b"t\n");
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
        assert!(e.to_string().contains("not a regular file"), "{e}");
        // Only the directory itself remains: the temp file was removed.
        assert_eq!(entries(dir.path()), vec!["sub".to_string()]);
        assert_eq!(fs::read(target.join("keep")).unwrap(), b"k");
    }

    #[test]
    fn path_without_file_name_is_refused() {
        let e = write_atomic(Path::new("no-such-dir/.."), b"x").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(e.to_string().contains("no file name"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn new_file_gets_default_permissions() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let (atomic, plain) = (dir.path().join("atomic"), dir.path().join("plain"));
        write_atomic(&atomic, b"x").unwrap();
        fs::write(&plain, b"x").unwrap();
        let mode = |p: &Path| fs::metadata(p).unwrap().permissions().mode();
        assert_eq!(mode(&atomic), mode(&plain));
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
