//! Run folders: one per run, never shared. A default folder (`runs/<UTC second>-<name>`) is
//! created exclusively (a second run in the same second gets `-2`, `-3`, ...); a folder the user
//! names (`--out`) must be new, empty, or hold an earlier rig run, which `--force` replaces whole
//! (its files removed first, so no folder mixes two runs). A `--out` that is a symbolic link is
//! refused: the run's files stay in the folder named (docs/decisions/0028-files-stay-in-their-folder.md).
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

/// What a run, a sweep or a report writes into its folder: the entries `--force` removes. Anything
/// else (a user's notes, a sharded sweep's `shards/`) is not the rig's to delete.
const RIG_FILES: [&str; 13] = [
    "run.mcap",
    "summary.json",
    "runs.csv",
    "table.csv",
    "table.md",
    "layout.json",
    "scenario.toml",
    "link.json",
    "merge.json",
    "compare.md",
    "cells",
    "runs",
    "report",
];

/// Whether the entry `name` of a run folder is one the rig wrote (see [`RIG_FILES`]): also its
/// plots, its external loops' logs and files left half-written (`*.part`).
fn rig_wrote(name: &str) -> bool {
    RIG_FILES.contains(&name)
        || name.ends_with(".png")
        || name.ends_with(".part")
        || (name.starts_with("external-") && name.ends_with(".log"))
}

/// A symbolic link to a character device in a run file's place (the full-disk tests' `/dev/full`):
/// writing it writes no file, so it is left where it is.
fn device_link(path: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt as _;
    std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink())
        && std::fs::metadata(path).is_ok_and(|m| m.file_type().is_char_device())
}

/// The names in `dir`, sorted (device links left out: see [`device_link`]).
fn entries(dir: &Path) -> Result<Vec<String>> {
    let mut names = vec![];
    for e in std::fs::read_dir(dir).with_context(|| format!("cannot list the run folder {}", dir.display()))? {
        let e = e.with_context(|| format!("cannot list the run folder {}", dir.display()))?;
        if !device_link(&e.path()) {
            names.push(e.file_name().to_string_lossy().into_owned());
        }
    }
    names.sort();
    Ok(names)
}

/// At most the first few of `names`, for a message.
fn some_of(names: &[String]) -> String {
    const SHOWN: usize = 5;
    let mut s = names.iter().take(SHOWN).map(String::as_str).collect::<Vec<_>>().join(", ");
    if names.len() > SHOWN {
        s.push_str(&format!(" and {} more", names.len() - SHOWN));
    }
    s
}

/// Makes `dir` (a folder the user named for what the rig writes) ready: created if need be,
/// refused when it is a symbolic link, locked against other runs. A comparison's folder is
/// claimed this way: what it writes there (`compare.md` and its plots) replaces an earlier
/// comparison's, through no link.
pub fn claim_folder(dir: &Path) -> Result<Claim> {
    Ok(Claim(lock_folder(dir)?))
}

fn lock_folder(dir: &Path) -> Result<std::fs::File> {
    use std::os::fd::AsRawFd as _;
    use std::os::unix::fs::OpenOptionsExt as _;
    if let Ok(m) = std::fs::symlink_metadata(dir)
        && m.file_type().is_symlink()
    {
        let to = std::fs::read_link(dir).map_or_else(|_| "somewhere".to_string(), |t| t.display().to_string());
        bail!(
            "{} is a symbolic link (to {to}): a run is written into a real folder only, so that its files stay in \
             the folder named; give the folder itself, or another --out",
            dir.display()
        );
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the run folder {}", dir.display()))?;
    // O_NOFOLLOW: a link swapped in since the check is not opened.
    let folder = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_DIRECTORY | libc::O_NOFOLLOW)
        .open(dir)
        .with_context(|| format!("cannot open the run folder {}", dir.display()))?;
    // SAFETY: flock on a descriptor this function owns; no memory is passed.
    if unsafe { libc::flock(folder.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let e = std::io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
            bail!("{} is being written by another run right now: choose another --out", dir.display());
        }
        return Err(e).with_context(|| format!("cannot lock the run folder {}", dir.display()));
    }
    Ok(folder)
}

/// A folder claimed for one run: it holds an exclusive `flock` on the folder until dropped (the
/// kernel drops it when the process ends, however it ends), so two runs given the same `--out`
/// at the same instant cannot both write into it.
#[derive(Debug)]
pub struct Claim(#[allow(dead_code)] std::fs::File);

/// Makes `dir` (a folder the user named) ready for a run: created if need be, locked against
/// other runs. Refused when it is a symbolic link, when it holds anything but a rig run, and when
/// it holds a run, unless `force`: then that run's files are removed first.
pub fn claim(dir: &Path, force: bool) -> Result<Claim> {
    let folder = lock_folder(dir)?;
    // Checked under the lock: a run that finished in it just before is seen.
    let names = entries(dir)?;
    if names.is_empty() {
        return Ok(Claim(folder));
    }
    let Some(file) = holds_run(dir) else {
        bail!(
            "{} is not empty and holds no rig run (it has {}): a run writes into a new or empty folder, or over an \
             earlier run with --force; choose another --out",
            dir.display(),
            some_of(&names)
        );
    };
    if !force {
        bail!(
            "{} already holds a run ({} is there): choose another --out, or pass --force to replace it",
            dir.display(),
            file.display()
        );
    }
    let foreign: Vec<String> = names.iter().filter(|n| !rig_wrote(n)).cloned().collect();
    if !foreign.is_empty() {
        bail!(
            "{} holds a run, and also {} that no rig run writes: --force replaces a rig run whole and deletes \
             nothing else; move those away first, or choose another --out",
            dir.display(),
            some_of(&foreign)
        );
    }
    // The earlier run goes whole (a sweep's cells/ and runs/ too): the new one never sits beside it.
    for n in &names {
        let p = dir.join(n);
        // A link is removed, never what it points to (remove_dir_all does not follow links either).
        let is_dir = std::fs::symlink_metadata(&p).is_ok_and(|m| m.is_dir());
        let removed = if is_dir { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
        removed.with_context(|| format!("--force: cannot remove {} of the earlier run", p.display()))?;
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
        let cases: [(Option<&str>, bool); 4] =
            [(None, false), (Some("run.mcap"), true), (Some("summary.json"), true), (Some("runs.csv"), true)];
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
            // The earlier run is gone before the new one writes.
            assert!(holds_run(&d).is_none(), "{file:?}");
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

    #[test]
    fn a_folder_of_someone_elses_files_is_refused_forced_or_not() {
        // Issue 26: a user's own position.png and layout.json were overwritten.
        let d = temp("foreign");
        std::fs::write(d.join("position.png"), "mine").unwrap();
        std::fs::write(d.join("layout.json"), "mine").unwrap();
        for force in [false, true] {
            let e = format!("{:#}", claim(&d, force).unwrap_err());
            assert!(e.contains("holds no rig run") && e.contains("layout.json, position.png"), "{e}");
        }
        assert_eq!(std::fs::read_to_string(d.join("layout.json")).unwrap(), "mine");
        // A run with a user's notes beside it: --force deletes neither.
        std::fs::write(d.join("summary.json"), "{}").unwrap();
        std::fs::write(d.join("notes.txt"), "mine").unwrap();
        let e = format!("{:#}", claim(&d, true).unwrap_err());
        assert!(e.contains("notes.txt") && e.contains("no rig run writes"), "{e}");
        assert!(d.join("summary.json").is_file() && d.join("position.png").is_file());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn force_removes_links_never_their_targets_and_a_linked_folder_is_refused() {
        let d = temp("links");
        let run = d.join("run");
        std::fs::create_dir_all(run.join("cells")).unwrap();
        std::fs::write(run.join("cells").join("0000.toml"), "x").unwrap();
        std::fs::write(d.join("outside.json"), "theirs").unwrap();
        std::os::unix::fs::symlink(d.join("outside.json"), run.join("summary.json")).unwrap();
        std::os::unix::fs::symlink(&d, run.join("runs")).unwrap();
        drop(claim(&run, true).unwrap());
        assert_eq!(std::fs::read_dir(&run).unwrap().count(), 0);
        assert_eq!(std::fs::read_to_string(d.join("outside.json")).unwrap(), "theirs");
        // A --out that is a link is refused, whatever it points to.
        std::os::unix::fs::symlink(&run, d.join("link")).unwrap();
        for force in [false, true] {
            let e = format!("{:#}", claim(&d.join("link"), force).unwrap_err());
            assert!(e.contains("is a symbolic link") && e.contains("real folder"), "{e}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
