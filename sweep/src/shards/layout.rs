//! Where a sharded sweep's files are: `DIR/shards/K-of-N/attempt-A/`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::ShardSpec;

/// `DIR/shards`.
pub fn shards_dir(dir: &Path) -> PathBuf {
    dir.join("shards")
}

/// `DIR/shards/K-of-N`.
pub fn shard_dir(dir: &Path, spec: ShardSpec) -> PathBuf {
    shards_dir(dir).join(spec.to_string())
}

/// `K-of-N`, as a folder name (digits only, `0 <= K < N`).
pub fn parse_shard_folder(name: &str) -> Option<ShardSpec> {
    let (k, n) = name.split_once("-of-")?;
    let num = |s: &str| if !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) { s.parse().ok() } else { None };
    let (k, n) = (num(k)?, num(n)?);
    (n > 0 && k < n).then_some(ShardSpec { k, n })
}

/// `attempt-A` (A >= 1), as a folder name.
pub fn parse_attempt_folder(name: &str) -> Option<u32> {
    let a = name.strip_prefix("attempt-")?;
    if a.is_empty() || !a.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    a.parse().ok().filter(|a| *a >= 1)
}

/// One entry of `DIR/shards/`.
#[derive(Debug, Clone)]
pub enum Entry {
    /// A `K-of-N` folder, with its `attempt-A` folders (ascending) and the entries in it that are
    /// not attempts.
    Shard { spec: ShardSpec, path: PathBuf, attempts: Vec<(u32, PathBuf)>, foreign: Vec<PathBuf> },
    /// Anything else: no shard of ours.
    Foreign(PathBuf),
}

/// The entries of `DIR/shards/` (none when it does not exist), in name order.
pub fn scan(dir: &Path) -> Result<Vec<Entry>> {
    let root = shards_dir(dir);
    let mut out = vec![];
    for (name, path) in sorted_entries(&root)? {
        match parse_shard_folder(&name).filter(|_| path.is_dir()) {
            None => out.push(Entry::Foreign(path)),
            Some(spec) => {
                let (mut attempts, mut foreign) = (vec![], vec![]);
                for (name, p) in sorted_entries(&path)? {
                    match parse_attempt_folder(&name).filter(|_| p.is_dir()) {
                        Some(a) => attempts.push((a, p)),
                        None => foreign.push(p),
                    }
                }
                attempts.sort_by_key(|(a, _)| *a);
                out.push(Entry::Shard { spec, path, attempts, foreign });
            }
        }
    }
    Ok(out)
}

fn sorted_entries(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(e).with_context(|| format!("cannot read the folder {}", dir.display())),
    };
    let mut v = vec![];
    for e in rd {
        let e = e.with_context(|| format!("cannot read the folder {}", dir.display()))?;
        v.push((e.file_name().to_string_lossy().into_owned(), e.path()));
    }
    v.sort();
    Ok(v)
}

/// The `K-of-N` folders under `DIR/shards/` (empty when there is none).
pub fn shard_folders(dir: &Path) -> Vec<PathBuf> {
    scan(dir)
        .unwrap_or_default()
        .into_iter()
        .filter_map(|e| match e {
            Entry::Shard { path, .. } => Some(path),
            Entry::Foreign(_) => None,
        })
        .collect()
}

/// Creates the next attempt folder of `spec` under `dir` (one past the highest there: a re-run
/// never writes into an earlier attempt, not even a deleted one's number), exclusively: two
/// shards started at once get two attempts.
pub fn new_attempt(dir: &Path, spec: ShardSpec) -> Result<(u32, PathBuf)> {
    let parent = shard_dir(dir, spec);
    std::fs::create_dir_all(&parent).with_context(|| format!("cannot create the shard folder {}", parent.display()))?;
    for _ in 0..1000 {
        let next = sorted_entries(&parent)?.iter().filter_map(|(n, _)| parse_attempt_folder(n)).max().unwrap_or(0) + 1;
        let path = parent.join(format!("attempt-{next}"));
        match std::fs::create_dir(&path) {
            Ok(()) => return Ok((next, path)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("cannot create the attempt folder {}", path.display())),
        }
    }
    bail!("cannot create an attempt folder in {}: others keep taking the next number", parent.display())
}

/// `path` relative to `dir`, for messages (`shards/2-of-4/attempt-1`).
pub fn rel(dir: &Path, path: &Path) -> String {
    path.strip_prefix(dir).unwrap_or(path).display().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folder_names_parse_strictly() {
        assert_eq!(parse_shard_folder("2-of-4"), Some(ShardSpec { k: 2, n: 4 }));
        assert_eq!(parse_shard_folder("02-of-4"), Some(ShardSpec { k: 2, n: 4 }));
        for bad in ["4-of-4", "2-of-0", "2of4", "+2-of-4", "2-of-4x", "-of-4", "a-of-b"] {
            assert_eq!(parse_shard_folder(bad), None, "{bad}");
        }
        assert_eq!(parse_attempt_folder("attempt-3"), Some(3));
        for bad in ["attempt-0", "attempt-", "attempt-1a", "attempt1", "Attempt-1"] {
            assert_eq!(parse_attempt_folder(bad), None, "{bad}");
        }
    }

    #[test]
    fn attempts_take_the_next_number_past_the_highest() {
        let d = std::env::temp_dir().join(format!("rig-sweep-attempts-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let spec = ShardSpec { k: 1, n: 3 };
        assert_eq!(new_attempt(&d, spec).unwrap().0, 1);
        assert_eq!(new_attempt(&d, spec).unwrap().0, 2);
        std::fs::remove_dir(shard_dir(&d, spec).join("attempt-1")).unwrap();
        let (a, p) = new_attempt(&d, spec).unwrap();
        assert_eq!((a, p), (3, d.join("shards/1-of-3/attempt-3")));
        let _ = std::fs::remove_dir_all(&d);
    }
}
