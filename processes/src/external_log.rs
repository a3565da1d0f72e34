//! An external loop's output, kept in `RUN_DIR/external-<loop>.log` up to a size: a loop that
//! prints without end must not fill the disk under the run's log. The loop writes into a pipe; a
//! thread of the launcher copies the first [`MAX_BYTES`] into the file and counts the rest,
//! reading it away so that the loop never blocks on its output. A write that fails (a full disk)
//! is named with the file and whose output it is, and the pipe is still drained.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How much of an external loop's output its log keeps: 16 MiB.
pub const MAX_BYTES: u64 = 16 << 20;

/// What a copy kept and dropped.
#[derive(Debug, Default)]
pub struct Copied {
    /// Bytes written to the file.
    pub kept: u64,
    /// Bytes read past the cap, or after a failed write, and not written.
    pub dropped: u64,
    /// The write that failed, if one did.
    pub error: Option<std::io::Error>,
}

/// Copies `from` into `to` until `from` ends: at most `cap` bytes written, the rest counted.
pub fn copy_capped(from: &mut impl Read, to: &mut impl Write, cap: u64) -> Copied {
    let mut copied = Copied::default();
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        let n = match from.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => break,
        };
        let room = cap.saturating_sub(copied.kept).min(n as u64) as usize;
        if copied.error.is_none() && room > 0 {
            match to.write_all(&buf[..room]) {
                Ok(()) => copied.kept += room as u64,
                Err(e) => {
                    copied.error = Some(e);
                    copied.dropped += room as u64;
                }
            }
        } else {
            copied.dropped += room as u64;
        }
        copied.dropped += (n - room) as u64;
    }
    if copied.error.is_none()
        && let Err(e) = to.flush()
    {
        copied.error = Some(e);
    }
    copied
}

/// The copy of one external loop's output, running.
pub struct ExternalLog {
    path: PathBuf,
    /// Whose output it is, as the run names it (`the external attitude loop`).
    whose: String,
    copier: JoinHandle<Copied>,
}

impl ExternalLog {
    /// Creates `path` and starts copying into it; the pipe's end to give the loop as its stdout
    /// and stderr.
    pub fn start(path: &Path, whose: &str) -> std::io::Result<(Self, std::io::PipeWriter)> {
        let mut file = rig_contract::files::create_new(path)?;
        let (mut reader, writer) = std::io::pipe()?;
        let copier = std::thread::Builder::new()
            .name("external-log".into())
            .spawn(move || copy_capped(&mut reader, &mut file, MAX_BYTES))?;
        Ok((Self { path: path.to_path_buf(), whose: whose.to_string(), copier }, writer))
    }

    /// Waits up to `wait` for the copy to end (the loop and all it started are gone, so the pipe
    /// closed); what to tell: notes (output dropped past the cap), a failed write as an error, and
    /// what was dropped, for the summary.
    pub fn finish(self, wait: Duration) -> Finished {
        let until = Instant::now() + wait;
        while !self.copier.is_finished() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(5));
        }
        let path = self.path.display();
        let mut done = Finished::default();
        if !self.copier.is_finished() {
            // Someone still holds the pipe open: what it writes from now on is not kept.
            done.notes.push(format!("{path}: {} still had its output open at the end of the run", self.whose));
            return done;
        }
        let Ok(c) = self.copier.join() else {
            done.error = Some(format!("{path}: the copy of {}'s output failed", self.whose));
            return done;
        };
        if c.dropped > 0 {
            done.dropped = Some(rig_metrics::DroppedOutput {
                process: self.whose.clone(),
                file: self.path.file_name().unwrap_or_default().to_string_lossy().into_owned(),
                kept_bytes: c.kept,
                dropped_bytes: c.dropped,
            });
        }
        if c.dropped > 0 && c.error.is_none() {
            done.notes.push(format!(
                "{} wrote {} of output: {path} keeps the first {}, the other {} bytes were dropped",
                self.whose,
                mib(c.kept + c.dropped),
                mib(c.kept),
                c.dropped
            ));
        }
        done.error = c.error.map(|e| {
            format!(
                "cannot write {path}, the output of {}: {e} ({} bytes kept, {} bytes after them lost)",
                self.whose, c.kept, c.dropped
            )
        });
        done
    }
}

/// How the copy of a loop's output ended.
#[derive(Debug, Default)]
pub struct Finished {
    /// What to say as warnings.
    pub notes: Vec<String>,
    /// A write that failed: the run failed.
    pub error: Option<String>,
    /// Output not kept, for the summary.
    pub dropped: Option<rig_metrics::DroppedOutput>,
}

fn mib(bytes: u64) -> String {
    format!("{:.2} MiB", bytes as f64 / (1u64 << 20) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disk that is full after `room` bytes.
    struct FullAfter {
        room: usize,
        got: Vec<u8>,
    }

    impl Write for FullAfter {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            if self.got.len() >= self.room {
                return Err(std::io::Error::from_raw_os_error(libc::ENOSPC));
            }
            let n = b.len().min(self.room - self.got.len());
            self.got.extend_from_slice(&b[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// Issue 26: a loop that printed without end filled the disk.
    #[test]
    fn output_past_the_cap_is_counted_and_dropped() {
        // (bytes printed, cap; kept)
        for (printed, cap, kept) in
            [(0, 10, 0), (5, 10, 5), (10, 10, 10), (1_000_000, 10, 10), (200_000, 150_000, 150_000)]
        {
            let input: Vec<u8> = (0..printed).map(|i| (i % 251) as u8).collect();
            let mut out = vec![];
            let c = copy_capped(&mut input.as_slice(), &mut out, cap);
            assert_eq!((c.kept, c.dropped), (kept, printed - kept), "{printed} {cap}");
            assert_eq!(out, input[..kept as usize], "{printed} {cap}");
            assert!(c.error.is_none());
        }
    }

    /// Issue 26: on a full disk the error blamed the recorder; the writer that hit it is named, and
    /// the loop's output is still read to its end (the loop does not block).
    #[test]
    fn a_full_disk_is_named_with_whose_output_it_is_and_the_pipe_is_drained() {
        let input = vec![7u8; 300_000];
        let mut disk = FullAfter { room: 100_000, got: vec![] };
        let c = copy_capped(&mut input.as_slice(), &mut disk, MAX_BYTES);
        assert_eq!(c.kept + c.dropped, 300_000, "every byte read");
        assert!(c.kept <= 100_000 && c.error.as_ref().is_some_and(|e| e.raw_os_error() == Some(libc::ENOSPC)));
        // Through the pipe and the thread, as a run does it.
        let d = std::env::temp_dir().join(format!("rig-external-log-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let path = d.join("external-attitude.log");
        let (log, mut writer) = ExternalLog::start(&path, "the external attitude loop").unwrap();
        writer.write_all(&vec![b'x'; 1000]).unwrap();
        drop(writer);
        let done = log.finish(Duration::from_secs(10));
        assert!(done.notes.is_empty() && done.error.is_none() && done.dropped.is_none(), "{done:?}");
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 1000);
        // An earlier file in its place is never written through or over.
        assert!(ExternalLog::start(&path, "the external attitude loop").is_err());
        // /dev/full in the log's place: every write fails as on a full disk.
        let full = d.join("external-position.log");
        std::os::unix::fs::symlink("/dev/full", &full).unwrap();
        let (log, mut writer) = ExternalLog::start(&full, "the external position loop").unwrap();
        writer.write_all(&vec![b'x'; 200_000]).unwrap();
        drop(writer);
        let done = log.finish(Duration::from_secs(10));
        let e = done.error.expect("the full disk is told");
        let want = format!("cannot write {}, the output of the external position loop: ", full.display());
        assert!(e.starts_with(&want), "{e}");
        assert!(e.contains("No space left on device") && e.contains("200000 bytes after them lost"), "{e}");
        let dropped = done.dropped.expect("for the summary");
        assert_eq!(
            (dropped.kept_bytes, dropped.dropped_bytes, dropped.file.as_str()),
            (0, 200_000, "external-position.log")
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
