//! A run-long sequence of `(t_ns, position, euler)` samples in bounded memory: the first
//! [`MEMORY_SAMPLES`] stay in memory; past that, samples go to an unnamed file in the temp
//! folder (created and unlinked at once, so nothing is left behind even on SIGKILL) and are read
//! back in order, exactly (bit for bit), as often as the summary needs.

use std::fs::File;
use std::io;
use std::os::unix::fs::FileExt;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

/// `(t_ns, position, euler)`.
pub type Sample = (u64, [f64; 3], [f64; 3]);

/// Samples held in memory before the rest goes to disk (56 bytes each: 4.1 s of 1 kHz states,
/// 41 s of 100 Hz references). Every buffer spills within the first minute of flight, so an hour
/// holds what a minute does (decision 0037); a spill is one write of 229 kB.
pub const MEMORY_SAMPLES: usize = 4096;
const RECORD: usize = 8 + 6 * 8;
/// Samples per read back from the file.
const READ_BATCH: usize = 1024;

/// An append-only sequence of samples, in memory up to [`MEMORY_SAMPLES`], then on disk.
#[derive(Default)]
pub struct Samples {
    /// The newest samples (all of them until the first spill; then a write buffer).
    memory: Vec<Sample>,
    /// The spilled ones, and how many it holds.
    file: Option<(File, u64)>,
    /// Why spilling stopped (then everything stays in memory, as before the spill existed).
    failed: Option<String>,
}

fn encode(s: &Sample, out: &mut Vec<u8>) {
    out.extend_from_slice(&s.0.to_le_bytes());
    for v in s.1.iter().chain(&s.2) {
        out.extend_from_slice(&v.to_bits().to_le_bytes());
    }
}

fn decode(b: &[u8]) -> Sample {
    let word = |i: usize| u64::from_le_bytes(b[8 * i..8 * i + 8].try_into().expect("8 bytes"));
    let f = |i: usize| f64::from_bits(word(i));
    (word(0), [f(1), f(2), f(3)], [f(4), f(5), f(6)])
}

/// An open, already unlinked file in `dir`, readable and writable by its owner only.
fn anonymous_file(dir: &std::path::Path) -> io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    static N: AtomicU64 = AtomicU64::new(0);
    for _ in 0..16 {
        let name: PathBuf = dir.join(format!(
            ".rig-summary-{}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed),
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos())
        ));
        match std::fs::OpenOptions::new().read(true).write(true).create_new(true).mode(0o600).open(&name) {
            Ok(f) => {
                std::fs::remove_file(&name)?;
                return Ok(f);
            }
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    Err(io::Error::new(io::ErrorKind::AlreadyExists, "no free temporary name"))
}

impl Samples {
    pub fn push(&mut self, s: Sample) {
        self.memory.push(s);
        if self.memory.len() >= MEMORY_SAMPLES
            && self.failed.is_none()
            && let Err(e) = self.spill()
        {
            let dir = std::env::temp_dir();
            let why = format!("cannot spill summary samples to {}: {e}", dir.display());
            eprintln!("rig: warning: {why}; keeping them in memory (set TMPDIR to a writable folder)");
            self.failed = Some(why);
        }
    }

    /// Moves the in-memory samples to the end of the file.
    fn spill(&mut self) -> io::Result<()> {
        if self.file.is_none() {
            self.file = Some((anonymous_file(&std::env::temp_dir())?, 0));
        }
        let (file, n) = self.file.as_mut().expect("just opened");
        let mut bytes = Vec::with_capacity(self.memory.len() * RECORD);
        for s in &self.memory {
            encode(s, &mut bytes);
        }
        file.write_all_at(&bytes, *n * RECORD as u64)?;
        *n += self.memory.len() as u64;
        self.memory.clear();
        Ok(())
    }

    pub fn len(&self) -> u64 {
        self.file.as_ref().map_or(0, |f| f.1) + self.memory.len() as u64
    }

    /// Every sample, when none went to disk.
    pub fn in_memory(&self) -> Option<&[Sample]> {
        self.file.is_none().then_some(self.memory.as_slice())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every sample from index `from` on, in order. A read error (the temp file's disk failing
    /// under the run) ends the sequence early and is reported on stderr.
    pub fn iter_from(&self, from: u64) -> impl Iterator<Item = Sample> + '_ {
        let spilled = self.file.as_ref().map_or(0, |f| f.1);
        let mut next = from;
        let mut batch: Vec<Sample> = Vec::new();
        let mut at = 0;
        std::iter::from_fn(move || {
            if at < batch.len() {
                at += 1;
                return Some(batch[at - 1]);
            }
            if next < spilled {
                let (file, _) = self.file.as_ref().expect("spilled");
                let n = (spilled - next).min(READ_BATCH as u64) as usize;
                let mut bytes = vec![0u8; n * RECORD];
                if let Err(e) = file.read_exact_at(&mut bytes, next * RECORD as u64) {
                    eprintln!("rig: warning: cannot read back spilled summary samples: {e}");
                    next = u64::MAX;
                    return None;
                }
                batch = bytes.chunks_exact(RECORD).map(decode).collect();
                next += n as u64;
                at = 1;
                return Some(batch[0]);
            }
            let i = usize::try_from(next.checked_sub(spilled)?).ok()?;
            let s = self.memory.get(i).copied()?;
            next += 1;
            Some(s)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spilled_samples_read_back_bit_for_bit_in_order() {
        let mut s = Samples::default();
        let n = 2 * MEMORY_SAMPLES as u64 + 123;
        let sample =
            |i: u64| (i * 7, [i as f64 * 0.1, -0.0, f64::MIN_POSITIVE], [1.0 / (i as f64 + 3.0), 1e300, -1e-300]);
        for i in 0..n {
            s.push(sample(i));
        }
        assert!(s.file.is_some(), "past the memory limit, samples are on disk");
        assert!(s.memory.len() < MEMORY_SAMPLES);
        assert_eq!(s.len(), n);
        let bits = |x: Sample| (x.0, x.1.map(f64::to_bits), x.2.map(f64::to_bits));
        assert!(s.iter_from(0).map(bits).eq((0..n).map(sample).map(bits)));
        assert!(s.iter_from(n - 5).map(bits).eq((n - 5..n).map(sample).map(bits)));
        assert_eq!(s.iter_from(n).count(), 0);
    }
}
