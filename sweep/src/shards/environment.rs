//! What a shard records about where it ran: the rig build, the host, the time, the Slurm job.

use std::io::Read as _;

use anyhow::{Context, Result};
use sha2::{Digest, Sha256};

use super::{Build, Host, SlurmJob};

/// The running executable: its absolute path, size and SHA-256.
pub fn build() -> Result<Build> {
    let exe = std::env::current_exe().context("cannot find the running rig executable")?;
    let mut f = std::fs::File::open(&exe).with_context(|| format!("cannot read {}", exe.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut size = 0u64;
    loop {
        let n = f.read(&mut buf).with_context(|| format!("cannot read {}", exe.display()))?;
        if n == 0 {
            break;
        }
        size += n as u64;
        h.update(&buf[..n]);
    }
    Ok(Build { exe, size, sha256: super::hex(&h.finalize()), version: env!("CARGO_PKG_VERSION").into() })
}

/// This host: its name, CPU model and libc version (`?` for what it does not say).
pub fn host() -> Host {
    Host { name: host_name(), cpu_model: cpu_model(), libc: libc_version() }
}

fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most `len` bytes into the buffer it is given.
    if unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } != 0 {
        return "?".into();
    }
    let end = buf.iter().position(|b| *b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

fn cpu_model() -> String {
    let text = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    text.lines()
        .find_map(|l| l.split_once(':').filter(|(k, _)| k.trim() == "model name").map(|(_, v)| v.trim().to_string()))
        .unwrap_or_else(|| "?".into())
}

fn libc_version() -> String {
    // SAFETY: glibc returns a pointer to a static, NUL-terminated string.
    let p = unsafe { libc::gnu_get_libc_version() };
    if p.is_null() {
        return "?".into();
    }
    // SAFETY: non-null and NUL-terminated (above).
    format!("glibc {}", unsafe { std::ffi::CStr::from_ptr(p) }.to_string_lossy())
}

/// The Slurm job of this process, from the variables Slurm sets.
pub fn slurm() -> SlurmJob {
    let var = |n: &str| std::env::var(n).ok().filter(|v| !v.is_empty());
    SlurmJob {
        job_id: var("SLURM_JOB_ID"),
        array_job_id: var("SLURM_ARRAY_JOB_ID"),
        array_task_id: var("SLURM_ARRAY_TASK_ID"),
    }
}

/// Now, UTC, as `2026-12-17T11:20:06Z`.
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    utc(secs)
}

/// Seconds since 1970 as an ISO 8601 UTC time.
pub fn utc(secs: u64) -> String {
    let (days, s) = ((secs / 86_400) as i64, secs % 86_400);
    // Days to a civil date (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let (era, doe) = (z.div_euclid(146_097), z.rem_euclid(146_097));
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", s / 3600, s / 60 % 60, s % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_times_read_as_dates() {
        assert_eq!(utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc(1_797_506_406), "2026-12-17T11:20:06Z");
    }

    #[test]
    fn this_host_and_build_are_named() {
        let h = host();
        assert!(!h.name.is_empty() && h.name != "?");
        assert!(h.libc.starts_with("glibc 2."), "{}", h.libc);
        let b = build().unwrap();
        assert_eq!(b.size, std::fs::metadata(&b.exe).unwrap().len());
        assert_eq!(b.sha256.len(), 64);
    }
}
