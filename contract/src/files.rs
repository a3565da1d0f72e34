//! Reading the files a rig is given (scenarios, sweep files, secrets): regular files only, and
//! of a bounded size. A FIFO, a device or a socket named as a scenario would block the reader
//! forever (a FIFO waits for a writer) or read without end (`/dev/zero`); a huge file would be
//! read whole before a line of it is checked.
//!
//! And files a command rewrites in place (a finished log, a summary) are replaced whole: a new
//! file, synced, then renamed over the old one, so a crash leaves the old file or the new one.
//! Every file the rig writes is created without following a symbolic link (`O_EXCL`,
//! `O_NOFOLLOW`), and a rename replaces a link itself, never the file it points to: what a run
//! writes stays in its folder (docs/decisions/0028-files-stay-in-their-folder.md).

use std::io::{Read as _, Write as _};
use std::path::{Path, PathBuf};

/// The largest text file a rig reads as configuration, bytes (the shipped scenarios are a few KB).
pub const MAX_TEXT_BYTES: u64 = 16 << 20;

/// Linux's `O_NONBLOCK`: opening a FIFO that another process swapped in after the check returns
/// at once instead of waiting for a writer.
const O_NONBLOCK: i32 = 0o4000;

/// The text of `path`, which must be a regular file of at most [`MAX_TEXT_BYTES`]. The error
/// says what the path is instead (the caller names the file).
pub fn read_text(path: &Path) -> std::io::Result<String> {
    use std::os::unix::fs::OpenOptionsExt as _;
    let kind = std::fs::metadata(path)?.file_type();
    if !kind.is_file() {
        return Err(not_regular(kind));
    }
    let file = std::fs::OpenOptions::new().read(true).custom_flags(O_NONBLOCK).open(path)?;
    // The file opened, not the one checked: the same checks again.
    let meta = file.metadata()?;
    if !meta.file_type().is_file() {
        return Err(not_regular(meta.file_type()));
    }
    if meta.len() > MAX_TEXT_BYTES {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{} bytes: a configuration file is at most {MAX_TEXT_BYTES} bytes", meta.len()),
        ));
    }
    let mut text = String::new();
    file.take(MAX_TEXT_BYTES + 1).read_to_string(&mut text)?;
    Ok(text)
}

fn not_regular(kind: std::fs::FileType) -> std::io::Error {
    use std::os::unix::fs::FileTypeExt as _;
    let what = if kind.is_dir() {
        "a folder"
    } else if kind.is_fifo() {
        "a FIFO (named pipe)"
    } else if kind.is_socket() {
        "a socket"
    } else if kind.is_char_device() || kind.is_block_device() {
        "a device"
    } else {
        "not a regular file"
    };
    std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{what}: only regular files are read"))
}

/// Linux's `O_NOFOLLOW`: opening a symbolic link fails (`ELOOP`) instead of opening its target.
const O_NOFOLLOW: i32 = 0o400000;

/// Creates `path` for writing, which must not exist: not even as a symbolic link (a link, even a
/// dangling one, is never followed). One exception: a link to a character device (the full-disk
/// tests put `/dev/full` in a log's place) is opened as the device it is, which holds no file.
pub fn create_new(path: &Path) -> std::io::Result<std::fs::File> {
    use std::os::unix::fs::{FileTypeExt as _, OpenOptionsExt as _};
    match std::fs::OpenOptions::new().write(true).create_new(true).custom_flags(O_NOFOLLOW).open(path) {
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            let link = std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink());
            if link && std::fs::metadata(path).is_ok_and(|m| m.file_type().is_char_device()) {
                return std::fs::OpenOptions::new().write(true).open(path);
            }
            let what = if link { "a symbolic link is in its place (never followed)" } else { "it exists already" };
            Err(std::io::Error::new(e.kind(), format!("cannot create {}: {what}", path.display())))
        }
        Err(e) => Err(context(e, format!("cannot create {}", path.display()))),
        Ok(f) => Ok(f),
    }
}

/// Writes `bytes` to `path` whole: beside it first, synced, then renamed over it ([`commit`]).
/// Neither the file beside nor `path` is followed when a symbolic link: the link is replaced.
pub fn replace_file(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let part = part_path(path);
    let written = (|| -> std::io::Result<()> {
        // A `.part` left by a crash (or planted as a link) goes first: it is never written through.
        match std::fs::remove_file(&part) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
            _ => {}
        }
        let mut f = create_new(&part)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&part);
        return Err(context(e, format!("cannot write {}", part.display())));
    }
    commit(&part, path)
}

/// `path` with `.part` appended: where [`replace_file`] writes before renaming.
pub fn part_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".part");
    path.with_file_name(name)
}

/// Syncs the finished `part` to disk, renames it over `path` and syncs the folder.
pub fn commit(part: &Path, path: &Path) -> std::io::Result<()> {
    std::fs::File::open(part)
        .and_then(|f| f.sync_all())
        .map_err(|e| context(e, format!("cannot sync {} to disk", part.display())))?;
    std::fs::rename(part, path).map_err(|e| context(e, format!("cannot replace {}", path.display())))?;
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    // A folder that cannot be opened for syncing (some file systems) still has the rename.
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// `e` with what was being done to which file in front of it.
fn context(e: std::io::Error, what: String) -> std::io::Error {
    std::io::Error::new(e.kind(), format!("{what}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_are_read() {
        let dir = std::env::temp_dir().join(format!("rig-files-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("fifo.toml");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid C string; mkfifo only creates a file.
        assert_eq!(unsafe { mkfifo(c.as_ptr(), 0o600) }, 0);
        std::fs::write(dir.join("ok.toml"), "a = 1\n").unwrap();
        // (path, the error names it as)
        let cases: [(&Path, Option<&str>); 5] = [
            (&dir.join("ok.toml"), None),
            (&fifo, Some("a FIFO")),
            (&dir, Some("a folder")),
            (Path::new("/dev/zero"), Some("a device")),
            (&dir.join("missing.toml"), Some("No such file")),
        ];
        for (path, want) in cases {
            match (read_text(path), want) {
                (Ok(t), None) => assert_eq!(t, "a = 1\n"),
                (Err(e), Some(w)) => assert!(e.to_string().contains(w), "{}: {e}", path.display()),
                (r, w) => panic!("{}: {r:?}, wanted {w:?}", path.display()),
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    unsafe extern "C" {
        fn mkfifo(path: *const std::ffi::c_char, mode: u32) -> i32;
    }

    #[test]
    fn replace_file_leaves_no_part_behind() {
        let d = std::env::temp_dir().join(format!("rig-files-replace-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("summary.json");
        std::fs::write(&p, "old").unwrap();
        replace_file(&p, b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
        assert!(!part_path(&p).exists());
        // A folder that cannot take the new file keeps the old one whole.
        let missing = d.join("no-such-folder").join("summary.json");
        assert!(replace_file(&missing, b"new").is_err());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn no_write_follows_a_symbolic_link() {
        let d = std::env::temp_dir().join(format!("rig-files-links-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let outside = d.join("outside.txt");
        std::fs::write(&outside, "theirs").unwrap();
        // GIVEN links in a file's place and in its `.part`'s, one dangling
        for (name, target) in [("a.json", &outside), ("b.json", &d.join("missing"))] {
            std::os::unix::fs::symlink(target, d.join(name)).unwrap();
            // WHEN the file is created anew: refused, naming the link
            let e = create_new(&d.join(name)).unwrap_err().to_string();
            assert!(e.contains("symbolic link"), "{e}");
            // WHEN it is replaced: the link is, its target is not
            replace_file(&d.join(name), b"ours").unwrap();
            assert_eq!(std::fs::read_to_string(d.join(name)).unwrap(), "ours");
        }
        std::os::unix::fs::symlink(&outside, part_path(&d.join("c.json"))).unwrap();
        replace_file(&d.join("c.json"), b"ours").unwrap();
        // THEN the file outside is as it was, and nothing dangles where the links were
        assert_eq!(std::fs::read_to_string(&outside).unwrap(), "theirs");
        assert!(!d.join("missing").exists());
        // A link to a device is the device (the full-disk tests' /dev/full).
        std::os::unix::fs::symlink("/dev/null", d.join("run.mcap")).unwrap();
        create_new(&d.join("run.mcap")).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }
}
