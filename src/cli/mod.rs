//! The commands: [`run`] sends each to its module; what several of them share is here.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rig_contract::msg::Role;
use rig_contract::scenario::Scenario;

use crate::exit::Exit;
use flags::{BaselineArgs, Command, RunArgs, VerdictArgs};

mod check;
pub(crate) mod flags;
mod folders;
mod logs;
mod run;
mod sim;
mod sweep;

/// Runs the command; its exit status, or the error `main` reports (exit 2).
pub(crate) fn run(cli: flags::Cli) -> Result<Exit> {
    match cli.command.unwrap_or_else(|| Command::Run(RunArgs::defaults())) {
        Command::Sim(args) => sim::sim(args),
        Command::Run(args) => run::run_rig(args),
        Command::Plant(a) => run::role_process(Role::Plant, a, None),
        Command::AttitudeCtl(a) => run::role_process(Role::Attitude, a, None),
        Command::PositionCtl(a) => run::role_process(Role::Position, a, None),
        Command::Recorder(a) => {
            rig_processes::recorder::main(a).map_err(|e| e.context("recorder process"))?;
            Ok(Exit::Success)
        }
        Command::Bridge(a) => {
            rig_processes::bridge::main(a).map_err(|e| e.context("bridge process"))?;
            Ok(Exit::Success)
        }
        Command::Join(a) => Ok(Exit::Joined(rig_processes::bridge::join(a, None)?)),
        Command::Report { log, json, compare, out, allow_partial } => {
            logs::report_log(log, json.as_deref(), &compare, out, allow_partial)
        }
        Command::Recover { input, output } => logs::recover_log(&input, output),
        Command::Layout { log, scenario, output } => logs::write_layout(&log, scenario.as_deref(), output),
        Command::Noise(a) => {
            rig_processes::noise::main(&load(a.scenario.as_deref())?, &a)?;
            Ok(Exit::Success)
        }
        Command::Baseline(a) => baseline(a),
        Command::Sweep(a) => sweep::sweep(a),
        Command::SweepMerge { dir } => sweep::sweep_merge(&dir),
        Command::Doctor => {
            print!("{}", rig_machine::doctor::report());
            Ok(Exit::Success)
        }
        Command::Check { scenarios, strict } => Ok(check::check_files(&scenarios, strict)),
    }
}

/// `rig baseline`: the machine's floor, printed (and written as JSON when asked).
fn baseline(a: BaselineArgs) -> Result<Exit> {
    let scenario = load(a.scenario.as_deref())?;
    seconds_arg("--seconds (seconds per part)", a.seconds, MAX_BASELINE_SECONDS)?;
    let about = rig_machine::baseline::estimated_seconds(&scenario, a.seconds);
    eprintln!("rig baseline: {} s per part, about {about:.0} s in all", a.seconds);
    let b = rig_machine::baseline::measure(&scenario, a.seconds)?.baseline;
    print!("{}", rig_machine::baseline::render(&b));
    if let Some(json) = a.json {
        std::fs::write(&json, serde_json::to_string_pretty(&b)? + "\n")
            .with_context(|| format!("cannot write {}", json.display()))?;
    }
    Ok(Exit::Success)
}

/// The scenario `rig sim` runs when given none (the same file as `scenarios/default.toml`).
const DEFAULT_SCENARIO: &str = include_str!("../../scenarios/default.toml");

fn load(path: Option<&Path>) -> Result<Scenario> {
    let s = match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::from_toml(DEFAULT_SCENARIO, "<built-in default scenario>")?,
    };
    check_plugins(&s, &path.map_or("<built-in default scenario>".to_string(), |p| p.display().to_string()))?;
    Ok(s)
}

/// A plugin law must be registered in this binary and accept its parameters.
fn check_plugins(s: &Scenario, origin: &str) -> Result<()> {
    rig_sim::check_plugins(s).map_err(|e| anyhow::anyhow!("{origin}: {e}"))
}

/// The longest part of a baseline block, s (`--seconds`, `--baseline-seconds`): an hour.
const MAX_BASELINE_SECONDS: f64 = 3600.0;

/// A number of seconds from the command line: finite, > 0 and at most `max`.
fn seconds_arg(flag: &str, x: f64, max: f64) -> Result<f64> {
    if !(x.is_finite() && x > 0.0 && x <= max) {
        anyhow::bail!("{flag}: must be > 0 and at most {max} s (got {x})");
    }
    Ok(x)
}

/// Evaluates the scenario's verdicts (and the golden comparison), prints them, writes JUnit XML
/// when asked; `true` when one failed.
fn judge(s: &Scenario, summary: &rig_metrics::Summary, a: &VerdictArgs) -> Result<bool> {
    use rig_metrics::verdict;
    let mut checks = verdict::evaluate(summary, &s.verdicts);
    if let Some(g) = &a.golden {
        let text =
            std::fs::read_to_string(g).with_context(|| format!("cannot read the golden summary {}", g.display()))?;
        let golden = rig_metrics::Summary::from_json(&text)
            .ok_or_else(|| anyhow::anyhow!("{}: not a rig summary.json", g.display()))?;
        if s.golden.tolerance.is_empty() {
            eprintln!("rig: warning: --golden given, but the scenario's [golden] names no tolerance: nothing compared");
        }
        checks.extend(verdict::compare_golden(summary, &golden, &s.golden));
    }
    print!("{}", verdict::render(&checks));
    if let Some(path) = &a.junit {
        rig_contract::files::replace_file(path, verdict::junit("rig", &[(s.name.clone(), checks.clone())]).as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("junit: {}", path.display());
    }
    Ok(verdict::failed(&checks))
}

/// Says where the run's layout is, when it wrote one (a viewer imports it: docs/foxglove.md).
fn print_layout(out_dir: &Path) {
    let path = out_dir.join(rig_analysis::layout::LAYOUT_FILE);
    if path.is_file() {
        println!("layout: {} (import it in Foxglove or Lichtblick: docs/foxglove.md)", path.display());
    }
}

/// Says where the plots are (a failure is a warning: the run and its log are already safe).
fn print_plots(drawn: Result<Vec<PathBuf>>) {
    match drawn {
        Ok(files) => {
            let names: Vec<String> =
                files.iter().filter_map(|f| f.file_name()).map(|f| f.to_string_lossy().into_owned()).collect();
            println!("plots: {}", names.join(", "));
        }
        Err(e) => eprintln!("rig: warning: {e:#}"),
    }
}
