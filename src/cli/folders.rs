//! Where a run or a sweep writes: `--out`, or a new folder under `runs/`.

use std::path::{Path, PathBuf};

use anyhow::Result;

/// The run's folder, created: `--out` (refused when it holds a run, unless `--force`), or a new
/// `runs/<UTC time>-<name>` no other run has.
pub(super) fn run_folder(out: Option<&Path>, force: bool, name: &str) -> Result<PathBuf> {
    match out {
        Some(dir) => {
            // Held until the command ends: no other run starts in this folder meanwhile.
            static CLAIMS: std::sync::Mutex<Vec<rig_processes::run_dir::Claim>> = std::sync::Mutex::new(Vec::new());
            let claim = rig_processes::run_dir::claim(dir, force)?;
            CLAIMS.lock().unwrap_or_else(|p| p.into_inner()).push(claim);
            Ok(dir.to_path_buf())
        }
        None => rig_processes::run_dir::create_unique(&default_run_dir(name)),
    }
}

/// `runs/<UTC time>-<scenario>`: one folder per run.
fn default_run_dir(name: &str) -> PathBuf {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (d, s) = (secs / 86_400, secs % 86_400);
    let (y, m, day) = rig_contract::time::civil_from_days(d as i64);
    let safe: String =
        name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
    PathBuf::from("runs").join(format!("{y:04}{m:02}{day:02}T{:02}{:02}{:02}Z-{safe}", s / 3600, s / 60 % 60, s % 60))
}
