//! Sharded sweeps: `rig sweep FILE --shard K/N --out DIR` flies cells `K, K+N, K+2N, ...` (dealt
//! round-robin, so every shard gets a mix of the sweep's corners and about the same work) into
//! `DIR/shards/K-of-N/attempt-A/`, a new attempt folder each time; `rig sweep-merge DIR` checks
//! that the latest complete attempts of all N shards make the whole sweep, once, from one sweep and
//! one rig build, and writes what the unsharded sweep writes ([`merge`]); [`survey`] says how far
//! each shard is from its files alone.
//!
//! An attempt folder holds `shard.json` ([`Manifest`]: what was run, by which build, where, when;
//! `state` becomes `complete` last, by a rename), `progress.json` ([`Progress`]), `results.json`
//! ([`stored`]), `cells/` and, for rig runs, `runs/`.

pub mod environment;
pub mod layout;
pub mod merge;
pub mod run;
pub mod stored;
pub mod survey;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::SweepFile;

pub use merge::{MergeOutcome, merge};
pub use run::{ShardOutcome, run_shard};
pub use survey::{ShardStatus, State, Survey, survey};

/// The version of `shard.json`, `progress.json` and `results.json`.
pub const FORMAT: u32 = 1;

/// Shard K of N.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ShardSpec {
    pub k: usize,
    pub n: usize,
}

impl std::str::FromStr for ShardSpec {
    type Err = String;

    /// `K/N` with `0 <= K < N`.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("`{s}` is not a shard: write K/N with 0 <= K < N (e.g. 0/4 .. 3/4)");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (k, n): (usize, usize) = (k.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if n == 0 || k >= n {
            return Err(bad());
        }
        Ok(Self { k, n })
    }
}

impl std::fmt::Display for ShardSpec {
    /// `K-of-N`, its folder's name.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}-of-{}", self.k, self.n)
    }
}

impl ShardSpec {
    /// The cells of a sweep of `total` this shard flies: `k, k+n, k+2n, ...`.
    pub fn share(&self, total: usize) -> Vec<usize> {
        (self.k..total).step_by(self.n).collect()
    }
}

/// How far an attempt got.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttemptState {
    /// Started; still flying, or killed (its files cannot tell which: the scheduler can).
    Running,
    /// Every cell flown, `results.json` and the run folders in place.
    Complete,
    /// Stopped by Ctrl-C (or the scheduler's SIGTERM) before its last cell.
    Interrupted,
    /// The shard itself failed (see `error`): a file it could not write or copy.
    Failed,
}

impl AttemptState {
    pub fn name(self) -> &'static str {
        match self {
            Self::Running => "running",
            Self::Complete => "complete",
            Self::Interrupted => "interrupted",
            Self::Failed => "failed",
        }
    }
}

/// The rig executable that flew a shard: a merge takes shards of one build only (plug-in laws
/// live in the user's binary; two builds may fly one scenario differently).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Build {
    /// Absolute path of the running executable.
    pub exe: PathBuf,
    pub size: u64,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
    /// The rig-sweep crate's version.
    pub version: String,
}

impl std::fmt::Display for Build {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({} bytes, sha256 {}, version {})",
            self.exe.display(),
            self.size,
            short(&self.sha256),
            self.version
        )
    }
}

/// Where a shard ran.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Host {
    pub name: String,
    /// `/proc/cpuinfo`'s first "model name".
    pub cpu_model: String,
    /// `gnu_get_libc_version()`.
    pub libc: String,
}

/// The Slurm job that ran a shard, when one did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlurmJob {
    pub job_id: Option<String>,
    pub array_job_id: Option<String>,
    pub array_task_id: Option<String>,
}

/// How the runs of a finished attempt ended.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counts {
    pub ok: usize,
    pub diverged: usize,
    pub failed: usize,
    pub interrupted: usize,
}

/// `shard.json`: written when the attempt starts, replaced whole when it ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: u32,
    pub state: AttemptState,
    /// The sweep's `name`.
    pub sweep: String,
    /// The sweep file, absolute.
    pub sweep_file: PathBuf,
    /// [`fingerprint`] of the expanded sweep.
    pub fingerprint: String,
    /// The sweep as flown (the file with the command line's mode and duration), TOML: a merge
    /// writes the tables from it, without the sweep file or its scenarios.
    pub sweep_toml: String,
    pub build: Build,
    pub shard: usize,
    pub shards: usize,
    /// Cells of the whole sweep.
    pub total_cells: usize,
    /// The cells this shard owns (whole-sweep indices).
    pub cells: Vec<usize>,
    pub host: Host,
    pub started_utc: String,
    pub ended_utc: Option<String>,
    pub slurm: SlurmJob,
    /// Where rig runs wrote before being copied into `runs/` (`--scratch`).
    pub scratch: Option<PathBuf>,
    pub counts: Option<Counts>,
    /// Why the shard failed (state `failed`).
    pub error: Option<String>,
}

impl Manifest {
    pub fn spec(&self) -> ShardSpec {
        ShardSpec { k: self.shard, n: self.shards }
    }

    /// The sweep it flew.
    pub fn flown_sweep(&self) -> Result<SweepFile> {
        toml::from_str(&self.sweep_toml).map_err(|e| anyhow::anyhow!("its sweep_toml: {}", e.message()))
    }
}

/// `progress.json`: the runs done so far, rewritten as they finish (at most about once a second).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Progress {
    pub format: u32,
    pub done: usize,
    pub of: usize,
    /// Whole-sweep indices of the runs that failed so far.
    pub failed: Vec<usize>,
    pub updated_utc: String,
}

/// Reads a JSON file of this module, checking its format version first (so that a newer rig's
/// file is named as such, not as a field this one does not know).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = rig_contract::files::read_text(path).with_context(|| format!("cannot read {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON (a damaged file?)", path.display()))?;
    match v.get("format").and_then(serde_json::Value::as_u64) {
        Some(f) if f == u64::from(FORMAT) => {}
        Some(f) => {
            bail!("{}: format {f}, this rig reads format {FORMAT} (another rig version wrote it)", path.display())
        }
        None => bail!("{}: no `format` field: not a rig shard file", path.display()),
    }
    serde_json::from_value(v).with_context(|| format!("{}: not a shard file this rig reads", path.display()))
}

/// Writes `value` as JSON to `path` whole (a new file renamed over the old): a killed shard leaves
/// the old file or the new one, never half of one.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).with_context(|| format!("cannot encode {}", path.display()))?;
    rig_contract::files::replace_file(path, format!("{text}\n").as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The fingerprint of an expanded sweep: SHA-256 over the sweep as flown (its `jobs` left out: it
/// changes no result), its mode, duration and tracked axis, and every cell's name and scenario in
/// order. An edited sweep file or base scenario changes it.
pub fn fingerprint<'a>(f: &SweepFile, cells: impl IntoIterator<Item = (&'a str, &'a str)>) -> Result<String> {
    let mut h = Sha256::new();
    let mut part = |bytes: &[u8]| {
        // Length-prefixed, so that no two sequences of parts hash the same bytes.
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(bytes);
    };
    part(b"rig sweep fingerprint 1");
    part(sweep_toml(f)?.as_bytes());
    part(f.mode.name().as_bytes());
    part(format!("{:?}", f.duration_s).as_bytes());
    part(f.track.as_bytes());
    for (name, toml) in cells {
        part(name.as_bytes());
        part(toml.as_bytes());
    }
    Ok(hex(&h.finalize()))
}

/// The sweep as flown, as TOML (its `jobs` zeroed: not part of what a shard flew), checked to
/// read back as the same sweep.
pub fn sweep_toml(f: &SweepFile) -> Result<String> {
    let mut f = f.clone();
    f.jobs = 0;
    let text = toml::to_string(&f).context("cannot write the sweep as TOML")?;
    let back: SweepFile = toml::from_str(&text).map_err(|e| anyhow::anyhow!("the sweep as TOML: {}", e.message()))?;
    if back != f {
        bail!("the sweep does not read back the same from TOML (a value TOML cannot hold?)");
    }
    Ok(text)
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The first 12 hex digits of a hash, as people compare them.
pub fn short(hash: &str) -> &str {
    &hash[..hash.len().min(12)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_specs_parse_and_name_their_folder() {
        let s: ShardSpec = "2/4".parse().unwrap();
        assert_eq!((s.k, s.n, s.to_string()), (2, 4, "2-of-4".to_string()));
        assert_eq!(s.share(11), vec![2, 6, 10]);
        for bad in ["4/4", "1/0", "x/2", "3", "-1/2", "1/2/3"] {
            let e = bad.parse::<ShardSpec>().unwrap_err();
            assert!(e.contains("K/N"), "{bad}: {e}");
        }
        // Every cell in exactly one shard.
        let mut all: Vec<usize> = (0..3).flat_map(|k| ShardSpec { k, n: 3 }.share(10)).collect();
        all.sort();
        assert_eq!(all, (0..10).collect::<Vec<_>>());
    }
}
