//! The commands on a log: `rig report`, `rig recover` and `rig layout`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rig_analysis::report;

use super::{load, print_plots};
use crate::exit::Exit;

/// A damaged log's error becomes its exit code; any other error stays one.
fn damaged_or(e: anyhow::Error) -> Result<Exit> {
    match e.downcast_ref::<report::DamagedLog>() {
        Some(d) => {
            eprintln!("rig: {d}");
            eprintln!(
                "rig: `--allow-partial` reports what could be read (marked partial); `rig recover` rewrites it without the damage"
            );
            Ok(Exit::DamagedLog)
        }
        None => Err(e),
    }
}

/// `rig report`: one log's summary, or runs side by side. A damaged log gives no figures (they
/// would be wrong) unless `allow_partial`, and then they are marked partial.
pub(super) fn report_log(
    log: Option<PathBuf>,
    json: Option<&Path>,
    compare: &[PathBuf],
    out: Option<PathBuf>,
    allow_partial: bool,
) -> Result<Exit> {
    if !compare.is_empty() {
        let out = out.unwrap_or_else(|| PathBuf::from("."));
        // A real folder, never a link to one, and no other run writing into it meanwhile.
        let _claim = rig_processes::run_dir::claim_folder(&out)?;
        let table = match report::compare(compare, &out, allow_partial) {
            Ok(t) => t,
            Err(e) => return damaged_or(e),
        };
        print!("{table}");
        println!("table and plots (compare.md, compare_x.png, compare_pitch_error.png) in {}", out.display());
        return Ok(Exit::Success);
    }
    let log = log.expect("clap requires a log without --compare");
    let r = match report::report(&log) {
        Ok(r) => r,
        Err(e) => return damaged_or(e),
    };
    if r.partial() && !allow_partial {
        return damaged_or(report::DamagedLog::new(&log, &r.read).into());
    }
    print!("{}", rig_metrics::render::render(&r.summary));
    if r.partial() {
        println!(
            "PARTIAL: {}\nthe figures above are from what could be read only",
            report::DamagedLog::new(&log, &r.read)
        );
    } else if !r.finished {
        println!(
            "this log was not finished (was the recorder killed?): everything up to its last whole chunk is summarised; `rig recover {}` writes it complete",
            log.display()
        );
    }
    if let Some(how) = &r.reduced {
        println!(
            "REDUCED: this log keeps less than every message ({how}): the figures above are the run's own \
             (its rig.summary record, from every message); the plots below are drawn from the kept samples"
        );
    }
    if let Some(json) = json {
        rig_contract::files::replace_file(json, (r.to_json()? + "\n").as_bytes())
            .with_context(|| format!("cannot write {}", json.display()))?;
        println!("summary: {}", json.display());
    }
    match report::plots(&log) {
        Ok(p) => {
            for why in &p.refused {
                println!("{why}");
            }
            // Beside the run's own plots, never over them: they were drawn from every message.
            print_plots(Ok(p.files));
            println!("plots written to {} (the run's own plots beside the log are left as they are)", p.dir.display());
        }
        Err(e) => print_plots(Err(e)),
    }
    Ok(Exit::Success)
}

/// `rig layout`: the Foxglove / Lichtblick layout of a log (its channels, its scenario's rotor
/// bounds), written beside it unless `-o`.
pub(super) fn write_layout(log: &Path, scenario: Option<&Path>, output: Option<PathBuf>) -> Result<Exit> {
    let scenario = scenario.map(|p| load(Some(p))).transpose()?;
    let layout = rig_analysis::layout::for_log(log, scenario)?;
    let output =
        output.unwrap_or_else(|| log.parent().unwrap_or(Path::new(".")).join(rig_analysis::layout::LAYOUT_FILE));
    // Whole, and through no link in its place.
    rig_contract::files::replace_file(&output, (serde_json::to_string_pretty(&layout)? + "\n").as_bytes())
        .with_context(|| format!("cannot write the layout to {}", output.display()))?;
    println!(
        "layout of {} written to {} (import it in Foxglove or Lichtblick: docs/foxglove.md)",
        log.display(),
        output.display()
    );
    Ok(Exit::Success)
}

/// `rig recover`: the readable part of a log, complete and indexed; exits 5 when it had to drop
/// something (each region named).
pub(super) fn recover_log(input: &Path, output: Option<PathBuf>) -> Result<Exit> {
    let output = output.unwrap_or_else(|| input.with_extension("recovered.mcap"));
    let r = report::recover(input, &output)?;
    println!("{} messages recovered into {}", r.messages, output.display());
    if r.dropped() {
        println!(
            "{} records what was dropped (its rig.losses metadata): `rig report` of it is partial, as of the original",
            output.display()
        );
    }
    if r.read.state == rig_recorder::read::LogState::Damaged {
        let damaged = report::DamagedLog::new(input, &r.read);
        if r.dropped() {
            eprintln!("rig: {damaged}");
            if damaged.rewritten {
                eprintln!(
                    "rig: those were lost before {} was rewritten; {} names them too",
                    input.display(),
                    output.display()
                );
            } else {
                eprintln!("rig: recover skipped those regions; everything else is in {}", output.display());
            }
            return Ok(Exit::DamagedLog);
        }
        eprintln!("rig: warning: {damaged}");
        eprintln!("rig: no message or metadata was lost: {} has them all, indexed anew", output.display());
    }
    Ok(Exit::Success)
}
