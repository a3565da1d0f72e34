//! `rig run` (the default command) and the role processes it starts (`rig plant`, ...).

use std::path::{Path, PathBuf};

use anyhow::Result;
use rig_contract::msg::Role;
use rig_contract::scenario::Scenario;
use rig_processes::common::ProcessArgs;
use rig_processes::launcher::{self, RunRequest};

use super::check::domain_checks;
use super::flags::RunArgs;
use super::folders::run_folder;
use super::{MAX_BASELINE_SECONDS, judge, load, print_layout, print_plots, seconds_arg};
use crate::exit::{Ending, Exit};

/// `rig plant`, `rig attitude-ctl`, `rig position-ctl`: one role of a run, as the launcher starts it.
pub(super) fn role_process(role: Role, args: ProcessArgs, out: Option<PathBuf>) -> Result<Exit> {
    rig_processes::run_role(role, args, out).map_err(|e| e.context(format!("{} process", role.name())))?;
    Ok(rig_processes::common::ended_by_signal().map_or(Exit::Success, Exit::Signal))
}

/// `rig run`: the scenario with its command-line overrides, flown by the launcher.
pub(super) fn run_rig(args: RunArgs) -> Result<Exit> {
    let mut scenario = load(args.scenario.as_deref())?;
    if let Some(mode) = args.mode {
        scenario.rig.mode = mode;
    }
    if let Some(d) = args.duration {
        scenario.duration_s = d;
    }
    external_overrides(&mut scenario, &args)?;
    // Overrides are validated like the file.
    let origin = args.scenario.as_ref().map_or("<built-in default scenario>".to_string(), |p| p.display().to_string());
    let scenario = Scenario::from_toml(&scenario.to_toml(), &format!("{origin} (with command-line overrides)"))?;
    domain_checks(&scenario, &origin, args.common.strict, args.duration.is_some())?;
    if args.baseline {
        seconds_arg("--baseline-seconds (seconds per part)", args.baseline_seconds, MAX_BASELINE_SECONDS)?;
    }
    let out_existed = args.common.out.as_ref().is_some_and(|o| o.exists());
    let out_dir = run_folder(args.common.out.as_deref(), args.common.force, &scenario.name)?;
    let fresh_folder = |dir: &Path| !out_existed && std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_none());
    let req = RunRequest {
        scenario,
        out_dir,
        json: args.json.clone(),
        run_id: args.run_id.clone(),
        process_bin: args.process_bin.clone(),
        verbose: true,
        baseline_seconds: args.baseline.then_some(args.baseline_seconds),
        remote: args.remote,
        live: args.live,
    };
    let fresh = fresh_folder(&req.out_dir);
    let run_report = launcher::run(&req).inspect_err(|_| {
        // A run refused before it started leaves no folder behind (only an empty one it made).
        if fresh {
            let _ = std::fs::remove_dir(&req.out_dir);
        }
    })?;
    let mut verdicts_failed = false;
    if let Some(summary) = &run_report.summary {
        print!("{}", rig_metrics::render::render(summary));
        verdicts_failed = judge(&req.scenario, summary, &args.verdicts)?;
    }
    for f in &run_report.failures {
        eprintln!("rig: {f}");
    }
    print_layout(&run_report.out_dir);
    if !run_report.plots.is_empty() {
        print_plots(Ok(run_report.plots.clone()));
    }
    println!("run folder: {}", run_report.out_dir.display());
    Ok(Exit::of(Ending {
        interrupted: run_report.interrupted,
        failed: !run_report.failures.is_empty(),
        verdicts_failed,
        diverged: run_report.summary.as_ref().is_some_and(|s| s.divergence.is_some()),
    }))
}

/// `--external LOOP`, `--external-cmd PROGRAM ARGS...` and `--external-timeout S` into the
/// scenario's `[external]` (where a sweep or a scenario file puts them too).
fn external_overrides(scenario: &mut Scenario, args: &RunArgs) -> Result<()> {
    use rig_contract::scenario::{ExternalLoop, ExternalRole};
    if args.external.is_empty() && args.external_cmd.is_empty() && args.external_timeout.is_none() {
        return Ok(());
    }
    let ext = scenario.external.get_or_insert_with(Default::default);
    for role in &args.external {
        let slot = match role {
            Role::Attitude => &mut ext.attitude,
            _ => &mut ext.position,
        };
        slot.get_or_insert_with(ExternalLoop::default);
    }
    if !args.external_cmd.is_empty() {
        let named: Vec<ExternalRole> = ext.loops().map(|(r, _)| r).collect();
        let which = match (args.external.as_slice(), named.as_slice()) {
            ([one], _) => {
                if *one == Role::Attitude {
                    ExternalRole::Attitude
                } else {
                    ExternalRole::Position
                }
            }
            ([], [one]) => *one,
            ([], []) => anyhow::bail!("--external-cmd: say which loop it flies with --external attitude (or position)"),
            _ => anyhow::bail!(
                "--external-cmd: two loops are external; give each its command in the scenario's \
                 [external.attitude] and [external.position] command = [...]"
            ),
        };
        let slot = match which {
            ExternalRole::Attitude => &mut ext.attitude,
            ExternalRole::Position => &mut ext.position,
        };
        slot.get_or_insert_with(ExternalLoop::default).command = args.external_cmd.clone();
    }
    if let Some(t) = args.external_timeout {
        ext.timeout_s = seconds_arg("--external-timeout", t, rig_contract::scenario::MAX_EXTERNAL_TIMEOUT_S)?;
    }
    if ext.attitude.is_none() && ext.position.is_none() {
        anyhow::bail!("--external-timeout: no loop is external (add --external attitude or position)");
    }
    Ok(())
}
