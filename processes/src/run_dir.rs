//! Run folders: one per run, never shared. A default folder (`runs/<UTC second>-<name>`) is
//! created exclusively (a second run in the same second gets `-2`, `-3`, ...); a folder the user
//! names (`--out`) that already holds a run is refused unless asked to write over it (`--force`).
//! (Files a command rewrites in place are replaced whole by `rig_contract::files::replace_file`.)

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// Files whose presence means a folder holds a run (`rig sim`, `rig run`) or a sweep.
pub const RUN_FILES: [&str; 3] = ["run.mcap", "summary.json", "runs.csv"];

/// How many suffixes a default folder tries before giving up (a thousand runs of one scenario
/// started in the same second is not a rig anyone runs).
const MAX_SUFFIX: u32 = 1000;

/// Creates `wanted` (its parents as needed) exclusively: when another run has it, the first free
/// `wanted-2`, `wanted-3`, ... Returns the folder created, which no other run can have.
pub fn create_unique(wanted: &Path) -> Result<PathBuf> {
    if let Some(parent) = wanted.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("cannot create the folder {}", parent.display()))?;
    }
    for n in 1..=MAX_SUFFIX {
        let candidate = if n == 1 {
            wanted.to_path_buf()
        } else {
            let mut name = wanted.file_name().unwrap_or_default().to_os_string();
            name.push(format!("-{n}"));
            wanted.with_file_name(name)
        };
        match std::fs::create_dir(&candidate) {
            Ok(()) => return Ok(candidate),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("cannot create the run folder {}", candidate.display())),
        }
    }
    bail!("cannot create the run folder {}: it and {MAX_SUFFIX} suffixed ones are taken", wanted.display())
}

/// The run file `dir` holds, if any (a regular file among [`RUN_FILES`]).
pub fn holds_run(dir: &Path) -> Option<PathBuf> {
    RUN_FILES.iter().map(|f| dir.join(f)).find(|p| p.is_file())
}

/// A folder claimed for one run: it holds an exclusive `flock` on the folder until dropped (the
/// kernel drops it when the process ends, however it ends), so two runs given the same `--out`
/// at the same instant cannot both write into it.
#[derive(Debug)]
pub struct Claim(#[allow(dead_code)] std::fs::File);

/// Makes `dir` (a folder the user named) ready for a run: created if need be, locked against
/// other runs, and refused when it already holds a run, unless `force`.
pub fn claim(dir: &Path, force: bool) -> Result<Claim> {
    use std::os::fd::AsRawFd as _;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the run folder {}", dir.display()))?;
    let folder = std::fs::File::open(dir).with_context(|| format!("cannot open the run folder {}", dir.display()))?;
    // SAFETY: flock on a descriptor this function owns; no memory is passed.
    if unsafe { libc::flock(folder.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let e = std::io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
            bail!("{} is being written by another run right now: choose another --out", dir.display());
        }
        return Err(e).with_context(|| format!("cannot lock the run folder {}", dir.display()));
    }
    // Checked under the lock: a run that finished in it just before is seen.
    if let Some(file) = holds_run(dir)
        && !force
    {
        bail!(
            "{} already holds a run ({} is there): choose another --out, or pass --force to write over it",
            dir.display(),
            file.display()
        );
    }
    Ok(Claim(folder))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("rig-run-dir-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_taken_default_folder_gets_the_next_suffix() {
        let d = temp("unique");
        let wanted = d.join("runs").join("20260101T000000Z-default");
        let got: Vec<PathBuf> = (0..3).map(|_| create_unique(&wanted).unwrap()).collect();
        assert_eq!(got[0], wanted);
        assert_eq!(got[1], d.join("runs").join("20260101T000000Z-default-2"));
        assert_eq!(got[2], d.join("runs").join("20260101T000000Z-default-3"));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn concurrent_creators_never_share_a_folder() {
        let d = temp("race");
        let wanted = d.join("same-second");
        let got: Vec<PathBuf> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..8).map(|_| s.spawn(|| create_unique(&wanted).unwrap())).collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let distinct: std::collections::BTreeSet<&PathBuf> = got.iter().collect();
        assert_eq!(distinct.len(), got.len(), "{got:?}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_folder_holding_a_run_is_refused_without_force() {
        // (file it holds, refused without --force)
        let cases: [(Option<&str>, bool); 5] = [
            (None, false),
            (Some("run.mcap"), true),
            (Some("summary.json"), true),
            (Some("runs.csv"), true),
            (Some("notes.txt"), false),
        ];
        for (i, (file, refused)) in cases.into_iter().enumerate() {
            let d = temp(&format!("claim-{i}"));
            if let Some(f) = file {
                std::fs::write(d.join(f), "x").unwrap();
            }
            let r = claim(&d, false).map(drop);
            assert_eq!(r.is_err(), refused, "{file:?}: {r:?}");
            if let Err(e) = r {
                let e = format!("{e:#}");
                assert!(e.contains("already holds a run") && e.contains("--force"), "{e}");
            }
            let forced = claim(&d, true).unwrap();
            // While one run has the folder, no other may start in it, forced or not.
            let e = format!("{:#}", claim(&d, true).unwrap_err());
            assert!(e.contains("being written by another run"), "{e}");
            drop(forced);
            let _ = std::fs::remove_dir_all(&d);
        }
        // A device in the folder's place of run.mcap is not a run (the full-disk tests use one).
        let d = temp("claim-device");
        std::os::unix::fs::symlink("/dev/null", d.join("run.mcap")).unwrap();
        claim(&d, false).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }
}
