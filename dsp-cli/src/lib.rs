//! The command-line layer shared by `dsp-train` and `dsp-codegen`: the only code in the
//! workspace that writes files, so that both tools write them the same way. (Quoting user text
//! in error lines is `dsp_codegen::infix::excerpt`, which the libraries use too.)
//!
//! The libraries (dsp-runtime, dsp-codegen, dsp-train) do no I/O; their binaries turn arguments
//! into a validated configuration, call the library, and write the results with
//! [`write_atomically`].

use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` so that a reader sees the old content or the new, never a part:
/// a temporary file in the destination's directory, synced, then renamed over it.
///
/// - A new file gets mode `0666` less the umask, as `>` in a shell would give it (a temporary
///   file alone would be `0600`); an existing file keeps its mode.
/// - A path that is a symbolic link is written through: the link stays and its target gets the
///   content (a policy linked into a firmware tree stays linked). A link to a missing file is
///   an error rather than a guess.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let target = resolve_links(path)?;
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let existing = std::fs::metadata(&target).ok().filter(|m| m.is_file());
    let mut file = new_file_builder().tempfile_in(dir)?;
    if let Some(meta) = &existing {
        file.as_file().set_permissions(meta.permissions())?;
    }
    file.write_all(bytes)?;
    file.as_file().sync_all()?;
    file.persist(&target).map_err(|e| e.error)?;
    Ok(())
}

#[cfg(unix)]
fn new_file_builder() -> tempfile::Builder<'static, 'static> {
    use std::os::unix::fs::PermissionsExt;
    let mut builder = tempfile::Builder::new();
    // open(2) applies the umask to this mode.
    builder.permissions(std::fs::Permissions::from_mode(0o666));
    builder
}

#[cfg(not(unix))]
fn new_file_builder() -> tempfile::Builder<'static, 'static> {
    tempfile::Builder::new()
}

/// The file a path names once symbolic links are followed (the path itself if it is none).
fn resolve_links(path: &Path) -> std::io::Result<PathBuf> {
    let mut current = path.to_path_buf();
    // As many links as the kernel follows before ELOOP.
    for _ in 0..40 {
        match std::fs::symlink_metadata(&current) {
            Ok(meta) if meta.file_type().is_symlink() => {
                let link = std::fs::read_link(&current)?;
                current = match current.parent() {
                    Some(parent) if link.is_relative() => parent.join(link),
                    _ => link,
                };
                if std::fs::symlink_metadata(&current).is_err() {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::NotFound,
                        format!("a symbolic link to {}, which does not exist", current.display()),
                    ));
                }
            }
            _ => return Ok(current),
        }
    }
    Err(std::io::Error::other("too many levels of symbolic links"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(unix)]
    #[test]
    fn new_files_follow_the_umask_and_existing_ones_keep_their_mode() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let fresh = dir.path().join("fresh.txt");
        write_atomically(&fresh, b"one").unwrap();
        let mode = std::fs::metadata(&fresh).unwrap().permissions().mode() & 0o777;
        // Whatever the umask, a new file is readable beyond its owner unless the umask says
        // otherwise: compare with a file created the ordinary way.
        let plain = dir.path().join("plain.txt");
        std::fs::write(&plain, b"x").unwrap();
        assert_eq!(mode, std::fs::metadata(&plain).unwrap().permissions().mode() & 0o777);

        std::fs::set_permissions(&fresh, std::fs::Permissions::from_mode(0o640)).unwrap();
        write_atomically(&fresh, b"two").unwrap();
        assert_eq!(std::fs::read(&fresh).unwrap(), b"two");
        assert_eq!(std::fs::metadata(&fresh).unwrap().permissions().mode() & 0o777, 0o640);
    }

    #[cfg(unix)]
    #[test]
    fn a_symbolic_link_is_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("real.json");
        std::fs::write(&target, b"old").unwrap();
        let link = dir.path().join("link.json");
        std::os::unix::fs::symlink("real.json", &link).unwrap();
        write_atomically(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"new");

        let dangling = dir.path().join("dangling.json");
        std::os::unix::fs::symlink("missing/nothing.json", &dangling).unwrap();
        let e = write_atomically(&dangling, b"x").unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
    }
}
