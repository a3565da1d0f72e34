//! Reading the files a rig is given (scenarios, sweep files, secrets): regular files only, and
//! of a bounded size. A FIFO, a device or a socket named as a scenario would block the reader
//! forever (a FIFO waits for a writer) or read without end (`/dev/zero`); a huge file would be
//! read whole before a line of it is checked.

use std::io::Read as _;
use std::path::Path;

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
}
