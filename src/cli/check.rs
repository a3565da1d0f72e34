//! `rig check`, and the checks every run makes before it flies (decision 0027).

use std::path::{Path, PathBuf};

use anyhow::Result;
use rig_contract::scenario::Scenario;

use super::load;
use crate::exit::Exit;

/// `rig check`: every file checked and reported (an error does not hide the files after it);
/// exit 2 when any fails. Settings that depend on this machine (a core it does not have) are
/// warnings, the same a run gives.
pub(super) fn check_files(paths: &[PathBuf], strict: bool) -> Exit {
    let mut failed = 0;
    for path in paths {
        if rig_sweep::is_sweep_file(path) {
            match check_sweep(path, strict) {
                Ok(()) => {}
                Err(e) => {
                    eprintln!("rig: {e:#}");
                    failed += 1;
                }
            }
            continue;
        }
        match load(Some(path)) {
            Ok(s) => {
                for w in rig_runtime::placement::core_warnings(&s, rig_runtime::rt::online_cores()) {
                    eprintln!("rig: warning: {}: {w}", path.display());
                }
                if let Err(e) = rig_processes::noise::check_cores(&s.noise.cpu, rig_processes::noise::online_cores()) {
                    eprintln!(
                        "rig: warning: {}: {e} (a realtime run with this noise stops before it starts)",
                        path.display()
                    );
                }
                // The listen address and the peers file, as `rig run --remote` checks them (a
                // relative peers_file is relative to where rig runs).
                if let Some(Err(e)) = s.remote.as_ref().map(rig_processes::bridge::check_remote) {
                    eprintln!("rig: {}: {e:#}", path.display());
                    failed += 1;
                    continue;
                }
                if let Err(e) = domain_checks(&s, &path.display().to_string(), strict, false) {
                    eprintln!("rig: {e:#}");
                    failed += 1;
                    continue;
                }
                println!("{}: ok", path.display());
            }
            Err(e) => {
                eprintln!("rig: {e:#}");
                failed += 1;
            }
        }
    }
    if failed > 0 {
        eprintln!("rig: {failed} of {} files failed the check", paths.len());
        Exit::Error
    } else {
        Exit::Success
    }
}

/// `rig check SWEEP.toml`: the whole matrix expanded and every cell validated as the sweep would,
/// then what it would run: the cells, the mode, and each external loop's command with its cells.
fn check_sweep(path: &Path, strict: bool) -> Result<()> {
    let p = sweep_checks(path, None, None, strict)?;
    println!("{}: ok (sweep `{}`: {} runs, {} mode)", path.display(), p.file.name, p.cells.len(), p.file.mode.name());
    let mut commands: Vec<(String, Vec<&str>)> = vec![];
    for c in &p.cells {
        for (role, l) in c.scenario.external.iter().flat_map(|e| e.loops()) {
            let line = format!("external {} loop: {}", role.key(), shell_words(&l.command));
            match commands.iter_mut().find(|(l, _)| *l == line) {
                Some((_, cells)) => cells.push(&c.name),
                None => commands.push((line, vec![&c.name])),
            }
        }
    }
    for (line, cells) in &commands {
        let span = match cells.as_slice() {
            [one] => one.to_string(),
            [first, .., last] => format!("{} cells, {first} to {last}", cells.len()),
            [] => unreachable!("a command comes with its cell"),
        };
        println!("  {line} ({span})");
    }
    Ok(())
}

/// The checks of decision 0027 that the scenario's own validation cannot make, run by `rig check`
/// and before every run: a verdict metric the run's summary will not have is an error (the run
/// would fly, then fail on it); a value that is legal but probably a mistake is a warning, printed
/// to stderr, or with `strict` an error.
/// `shortened`: the run's duration was cut on purpose (`--duration`), so a time past its end is
/// a warning; in the scenario as written it is an error (decision 0027).
pub(super) fn domain_checks(s: &Scenario, origin: &str, strict: bool, shortened: bool) -> Result<()> {
    let mut errors: Vec<String> =
        rig_metrics::verdict::unknown_metrics(s).into_iter().map(|(field, m)| format!("{field}: {m}")).collect();
    for w in s.lint() {
        if w.outside_run && !shortened {
            errors.push(format!("{}: {}", w.path, w.message));
        } else if strict {
            errors.push(format!("{}: {} (a warning; --strict makes it an error)", w.path, w.message));
        } else {
            eprintln!("rig: warning: {origin}: {}: {}", w.path, w.message);
        }
    }
    match errors.as_slice() {
        [] => Ok(()),
        [one] => anyhow::bail!("{origin}: {one}"),
        many => anyhow::bail!("{origin}: {} problems:\n  {}", many.len(), many.join("\n  ")),
    }
}

/// A sweep expanded and each cell given [`domain_checks`], each finding said once with the cells
/// it holds for (a sweep of 96 cells would otherwise say one warning 96 times).
pub(super) fn sweep_checks(
    path: &Path,
    mode: Option<rig_sweep::SweepMode>,
    duration_s: Option<f64>,
    strict: bool,
) -> Result<rig_sweep::Prepared> {
    let opts = rig_sweep::SweepOptions { out_dir: PathBuf::new(), jobs: None, mode, duration_s };
    let p = rig_sweep::prepare(path, &opts)?;
    // (is an error, field and message) -> the cells it holds for, in cell order.
    let mut found: Vec<((bool, String), Vec<String>)> = vec![];
    for c in &p.cells {
        let errors = rig_metrics::verdict::unknown_metrics(&c.scenario).into_iter().map(|(f, m)| (true, f, m));
        // A sweep that sets its own duration shortens its runs on purpose (decision 0027).
        let shortened = duration_s.is_some() || p.file.duration_s.is_some();
        let warnings = c.scenario.lint().into_iter().map(|w| {
            if w.outside_run && !shortened {
                return (true, w.path, w.message);
            }
            let message =
                if strict { format!("{} (a warning; --strict makes it an error)", w.message) } else { w.message };
            (strict, w.path, message)
        });
        let label: Vec<String> = c
            .values
            .iter()
            .enumerate()
            .map(|(a, v)| format!("{}={}", p.file.axis[a].name, p.file.axis[a].values[*v].name))
            .collect();
        let cell = if label.is_empty() { c.name.clone() } else { format!("{} ({})", c.name, label.join(", ")) };
        for (error, field, message) in errors.chain(warnings) {
            let key = (error, format!("{field}: {message}"));
            match found.iter_mut().find(|(k, _)| *k == key) {
                Some((_, cells)) => cells.push(cell.clone()),
                None => found.push((key, vec![cell.clone()])),
            }
        }
    }
    let total = p.cells.len();
    let which = |cells: &[String]| match cells {
        [one] if total > 1 => format!("cell {one}"),
        _ if cells.len() == total => "every cell".to_string(),
        [first, ..] => format!("{} of {total} cells, the first {first}", cells.len()),
        [] => unreachable!("a finding comes with its cell"),
    };
    let mut errors = vec![];
    for ((error, text), cells) in &found {
        if *error {
            errors.push(format!("{}: {text}", which(cells)));
        } else {
            eprintln!("rig: warning: {}: {}: {text}", path.display(), which(cells));
        }
    }
    match errors.as_slice() {
        [] => Ok(p),
        [one] => anyhow::bail!("{}: {one}", path.display()),
        many => anyhow::bail!("{}: {} problems:\n  {}", path.display(), many.len(), many.join("\n  ")),
    }
}

/// An argv as a user would type it (each word quoted when it needs it).
fn shell_words(argv: &[String]) -> String {
    argv.iter()
        .map(|a| {
            if !a.is_empty() && a.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c)) {
                a.clone()
            } else {
                format!("'{}'", a.replace('\'', "'\\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}
