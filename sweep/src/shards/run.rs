//! Flying one shard: `rig sweep FILE --shard K/N --out DIR [--scratch S]`.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};

use super::layout::{self, Entry};
use super::stored::{ResultsFile, StoredResult};
use super::{AttemptState, Counts, FORMAT, Manifest, Progress, ShardSpec, environment};
use crate::run::{self as fly, CellResult, Status};
use crate::{Prepared, SweepOptions, SweepOutcome, matrix, report};

/// What a shard made.
#[derive(Debug)]
pub struct ShardOutcome {
    /// Its runs, as a sweep of its own cells (the table is the shard's share only).
    pub sweep: SweepOutcome,
    pub spec: ShardSpec,
    pub attempt: u32,
    /// `DIR/shards/K-of-N/attempt-A`.
    pub attempt_dir: PathBuf,
    /// Cells of the whole sweep.
    pub total_cells: usize,
}

/// Flies shard `spec` of the sweep in `file` into `opts.out_dir/shards/K-of-N/attempt-A/`. With
/// `scratch`, rig runs write under it (node-local storage) and are copied into the attempt's
/// `runs/` at the end.
pub fn run_shard(
    file: &Path,
    opts: &SweepOptions,
    spec: ShardSpec,
    scratch: Option<&Path>,
    stop: &(dyn Fn() -> bool + Sync),
) -> Result<ShardOutcome> {
    let dir = &opts.out_dir;
    let Prepared { file: f, cells, cases, jobs } = crate::prepare(file, opts)?;
    let total = cells.len();
    if spec.n > total {
        bail!(
            "--shard {}/{}: the sweep has {total} runs, so at most {total} shards (a shard of no runs is no use)",
            spec.k,
            spec.n
        );
    }
    let tomls: Vec<String> = cells.iter().map(|c| c.scenario.to_toml()).collect();
    let fingerprint = super::fingerprint(&f, cells.iter().zip(&tomls).map(|(c, t)| (c.name.as_str(), t.as_str())))?;
    let sweep_file = std::path::absolute(file).with_context(|| format!("cannot resolve {}", file.display()))?;
    let build = environment::build()?;
    check_folder(dir, spec, &fingerprint, &sweep_file, &f.name, &build)?;
    if let Some(s) = scratch
        && f.mode == crate::SweepMode::Sim
    {
        eprintln!("rig sweep: --scratch {}: sim runs write no run folders, nothing goes there", s.display());
    }

    let (attempt, attempt_dir) = layout::new_attempt(dir, spec)?;
    let owned = spec.share(total);
    let mut manifest = Manifest {
        format: FORMAT,
        state: AttemptState::Running,
        sweep: f.name.clone(),
        sweep_file,
        fingerprint: fingerprint.clone(),
        sweep_toml: super::sweep_toml(&f)?,
        build,
        shard: spec.k,
        shards: spec.n,
        total_cells: total,
        cells: owned.clone(),
        host: environment::host(),
        started_utc: environment::utc_now(),
        ended_utc: None,
        slurm: environment::slurm(),
        scratch: scratch.map(Path::to_path_buf),
        counts: None,
        error: None,
    };
    let manifest_path = attempt_dir.join("shard.json");
    super::write_json(&manifest_path, &manifest)?;
    // From here on, a failure is also written into shard.json (state `failed`).
    let result =
        fly_owned(&f, &cases, cells, &tomls, &owned, jobs, spec, &attempt_dir, attempt, scratch, &fingerprint, stop);
    manifest.ended_utc = Some(environment::utc_now());
    match result {
        Err(e) => {
            manifest.state = AttemptState::Failed;
            manifest.error = Some(format!("{e:#}"));
            // The first error is the one to say; a second (the disk is gone) adds nothing.
            let _ = super::write_json(&manifest_path, &manifest);
            Err(e.context(format!("shard {spec} (attempt {attempt}, {})", attempt_dir.display())))
        }
        Ok((sweep, counts)) => {
            manifest.counts = Some(counts);
            manifest.state = if sweep.interrupted { AttemptState::Interrupted } else { AttemptState::Complete };
            // Last: `complete` means every other file of the attempt is in place.
            super::write_json(&manifest_path, &manifest)?;
            Ok(ShardOutcome { sweep, spec, attempt, attempt_dir, total_cells: total })
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn fly_owned(
    f: &crate::SweepFile,
    cases: &[matrix::Case],
    cells: Vec<matrix::Cell>,
    tomls: &[String],
    owned: &[usize],
    jobs: usize,
    spec: ShardSpec,
    attempt_dir: &Path,
    attempt: u32,
    scratch: Option<&Path>,
    fingerprint: &str,
    stop: &(dyn Fn() -> bool + Sync),
) -> Result<(SweepOutcome, Counts)> {
    let total = cells.len();
    crate::write_cells(attempt_dir, owned.iter().map(|&i| (cells[i].name.as_str(), tomls[i].as_bytes())))?;
    let mine: Vec<matrix::Cell> = cells.into_iter().filter(|c| c.index % spec.n == spec.k).collect();
    let jobs = jobs.min(mine.len().max(1));
    let rig_runs = f.mode != crate::SweepMode::Sim;
    let runs_dir = attempt_dir.join("runs");
    let fly_dir = match scratch {
        Some(s) if rig_runs => s.join(format!("{spec}-attempt-{attempt}")),
        _ => runs_dir.clone(),
    };
    eprintln!(
        "rig sweep: shard {spec}: {} of the sweep's {} runs (every {}th from run {}), mode {}, {jobs} at a time, into {}",
        mine.len(),
        total,
        spec.n,
        spec.k,
        f.mode.name(),
        attempt_dir.display()
    );
    let progress = ProgressFile::new(attempt_dir.join("progress.json"), mine.len())?;
    let started = Instant::now();
    let results = fly::fly_all_with(&mine, f.mode, jobs, &f.track, &fly_dir, stop, &|r| progress.record(r));
    let elapsed_s = started.elapsed().as_secs_f64();
    progress.flush()?;
    let expected = mine.len();
    let done: Vec<(matrix::Cell, CellResult)> =
        mine.into_iter().zip(results).filter_map(|(c, r)| r.map(|r| (c, r))).collect();
    let (mine, results): (Vec<_>, Vec<_>) = done.into_iter().unzip();
    let stored = ResultsFile::new(
        FORMAT,
        spec.k,
        spec.n,
        fingerprint.to_string(),
        results.iter().map(StoredResult::from).collect(),
    );
    super::write_json(&attempt_dir.join("results.json"), &stored)?;
    if fly_dir != runs_dir && fly_dir.exists() {
        copy_runs(&fly_dir, &runs_dir)?;
    }
    let count = |s: Status| results.iter().filter(|r| r.status == s).count();
    let counts = Counts {
        ok: count(Status::Ok),
        diverged: count(Status::Diverged),
        failed: count(Status::Failed),
        interrupted: count(Status::Interrupted),
    };
    let places: Vec<matrix::Place> = mine.iter().map(matrix::Cell::place).collect();
    let groups = report::groups(&places, &results);
    let per_group = cases.len() * f.seeds.list().len();
    let (_, md) = report::tables(f, &groups, per_group)?;
    // The shard's share, labelled so that no one takes it for the sweep's table.
    let md = md.replacen(
        &format!("# Sweep `{}`", f.name),
        &format!(
            "# Shard {spec} of sweep `{}`: {} of its runs (a share, not the sweep's table: `rig sweep-merge` assembles that)",
            f.name,
            results.len()
        ),
        1,
    );
    let outcome = crate::outcome(f, cases, &places, results, expected, elapsed_s, jobs, md, vec![]);
    Ok((outcome, counts))
}

/// `progress.json`, rewritten at most about once a second (and at the end).
struct ProgressFile {
    path: PathBuf,
    state: Mutex<(Progress, Instant)>,
}

impl ProgressFile {
    fn new(path: PathBuf, of: usize) -> Result<Self> {
        let p = Progress { format: FORMAT, done: 0, of, failed: vec![], updated_utc: environment::utc_now() };
        super::write_json(&path, &p)?;
        Ok(Self { path, state: Mutex::new((p, Instant::now())) })
    }

    fn record(&self, r: &CellResult) {
        let mut g = self.state.lock().unwrap_or_else(|e| e.into_inner());
        g.0.done += 1;
        if r.status == Status::Failed {
            g.0.failed.push(r.index);
            g.0.failed.sort_unstable();
        }
        if g.1.elapsed().as_secs_f64() >= 1.0 {
            g.0.updated_utc = environment::utc_now();
            // Progress is a hint for `rig sweep status`: a write that fails now is retried at
            // the next run, and the end's write reports its error.
            if super::write_json(&self.path, &g.0).is_ok() {
                g.1 = Instant::now();
            }
        }
    }

    fn flush(&self) -> Result<()> {
        let mut g = self.state.lock().unwrap_or_else(|e| e.into_inner());
        g.0.updated_utc = environment::utc_now();
        super::write_json(&self.path, &g.0)
    }
}

/// Copies the run folders under `from` (scratch) into `to`, then removes `from`. A copy that fails
/// is an error naming both paths; then nothing is removed (neither the scratch copy nor what was
/// copied already).
pub fn copy_runs(from: &Path, to: &Path) -> Result<()> {
    copy_tree(from, to)?;
    std::fs::remove_dir_all(from).with_context(|| {
        format!("copied the runs to {}, but cannot remove their scratch copy {}", to.display(), from.display())
    })
}

fn copy_tree(from: &Path, to: &Path) -> Result<()> {
    let err = |e: std::io::Error| anyhow!("cannot copy {} to {}: {e}", from.display(), to.display());
    std::fs::create_dir_all(to).map_err(err)?;
    let mut entries: Vec<_> = std::fs::read_dir(from).map_err(err)?.collect::<Result<_, _>>().map_err(err)?;
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let (src, dst) = (e.path(), to.join(e.file_name()));
        let kind = e.file_type().map_err(err)?;
        if kind.is_dir() {
            copy_tree(&src, &dst)?;
        } else if kind.is_symlink() {
            let target = std::fs::read_link(&src).map_err(err)?;
            std::os::unix::fs::symlink(&target, &dst)
                .map_err(|e| anyhow!("cannot copy {} to {}: {e}", src.display(), dst.display()))?;
        } else {
            std::fs::copy(&src, &dst)
                .map_err(|e| anyhow!("cannot copy {} to {}: {e}", src.display(), dst.display()))?;
        }
    }
    Ok(())
}

/// Refuses to add a shard to a sweep folder that holds another sweep: shards of another split
/// (N), of another expanded sweep (fingerprint) or of another rig build, or an unsharded sweep's
/// outputs. The merge would refuse them; this says so before the shard's runs are flown.
fn check_folder(
    dir: &Path,
    spec: ShardSpec,
    fingerprint: &str,
    sweep_file: &Path,
    name: &str,
    build: &super::Build,
) -> Result<()> {
    if dir.join("runs.csv").is_file() && !dir.join(super::merge::MARKER).is_file() {
        bail!(
            "{} holds an unsharded sweep (its runs.csv): a shard goes into a folder of shards only; choose another --out",
            dir.display()
        );
    }
    for entry in layout::scan(dir)? {
        let Entry::Shard { spec: other, path, attempts, .. } = entry else { continue };
        if other.n != spec.n {
            bail!(
                "{} holds shards of a split into {} ({}), this is shard {spec}: use --shard K/{} or another --out",
                dir.display(),
                other.n,
                layout::rel(dir, &path),
                other.n
            );
        }
        for (_, a) in attempts {
            // An attempt starting right now may have no shard.json yet; a damaged one is the
            // merge's to name.
            let Ok(m) = super::read_json::<Manifest>(&a.join("shard.json")) else { continue };
            let at = layout::rel(dir, &a);
            if m.fingerprint != fingerprint {
                let what = if m.sweep_file.as_path() != sweep_file || m.sweep != name {
                    format!("another sweep ({}, sweep `{}`)", m.sweep_file.display(), m.sweep)
                } else {
                    "the same sweep file, but other cells: it or its scenarios were edited since, or other --mode/--duration"
                        .to_string()
                };
                bail!(
                    "{} holds {at}, a shard of {what} (fingerprint {} here, {} there): choose another --out",
                    dir.display(),
                    super::short(fingerprint),
                    super::short(&m.fingerprint)
                );
            }
            if &m.build != build {
                bail!(
                    "{} holds {at}, flown by another rig build ({}; this is {}): the merge takes one build only, so \
                     run every shard with the same executable, or choose another --out",
                    dir.display(),
                    m.build,
                    build
                );
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scratch_copy_that_fails_names_both_paths_and_removes_nothing() {
        let d = std::env::temp_dir().join(format!("rig-sweep-scratch-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let (from, to) = (d.join("scratch"), d.join("shard").join("runs"));
        std::fs::create_dir_all(from.join("0000")).unwrap();
        std::fs::write(from.join("0000").join("run.mcap"), "log").unwrap();
        std::os::unix::fs::symlink("run.mcap", from.join("0000").join("latest")).unwrap();
        // The shard's runs/ cannot be made: a file is in its place.
        std::fs::create_dir_all(d.join("shard")).unwrap();
        std::fs::write(&to, "not a folder").unwrap();
        let e = format!("{:#}", copy_runs(&from, &to).unwrap_err());
        assert!(e.contains(&from.display().to_string()) && e.contains(&to.display().to_string()), "{e}");
        assert!(from.join("0000").join("run.mcap").is_file(), "the scratch copy is kept");
        // Once it can be made: copied (links as links), and the scratch copy removed.
        std::fs::remove_file(&to).unwrap();
        copy_runs(&from, &to).unwrap();
        assert_eq!(std::fs::read_to_string(to.join("0000").join("run.mcap")).unwrap(), "log");
        assert_eq!(std::fs::read_link(to.join("0000").join("latest")).unwrap(), Path::new("run.mcap"));
        assert!(!from.exists());
        let _ = std::fs::remove_dir_all(&d);
    }
}
