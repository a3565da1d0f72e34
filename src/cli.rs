//! `rig`: the command users run. A thin shell over the libraries: parse, load, run, report.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use rig_analysis::{plots, report};
use rig_contract::msg::Role;
use rig_contract::scenario::RunMode;
use rig_contract::scenario::Scenario;
use rig_contract::sink::MessageSink;
use rig_metrics::{SummaryBuilder, Wall};
use rig_processes::common::ProcessArgs;
use rig_processes::launcher::{self, RunRequest};
use rig_recorder::{McapSink, TimeBase};
use rig_sim::Simulation;
use rig_sim::schedule::LoopId;

/// The scenario `rig sim` runs when given none (the same file as `scenarios/default.toml`).
const DEFAULT_SCENARIO: &str = include_str!("../scenarios/default.toml");

/// `rig`'s `main`: parses the command line and runs it. A crate that brings its own laws
/// registers them ([`attitude_ctl::plugin::register`]) and then calls this from its own `main`, so
/// that its binary is a whole rig (the launcher starts each process from the running executable).
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("rig: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command.unwrap_or_else(|| Command::Run(RunArgs::defaults())) {
        Command::Sim(args) => sim(args),
        Command::Run(args) => run_rig(args),
        Command::Plant(a) => role(Role::Plant, a, None),
        Command::AttitudeCtl(a) => role(Role::Attitude, a, None),
        Command::PositionCtl(a) => role(Role::Position, a, None),
        Command::Recorder(a) => {
            rig_processes::recorder::main(a).map_err(|e| e.context("recorder process"))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bridge(a) => {
            rig_processes::bridge::main(a).map_err(|e| e.context("bridge process"))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Join(a) => Ok(ExitCode::from(rig_processes::bridge::join(a, None)?)),
        Command::Report { log, json, compare, out, allow_partial } => {
            report_log(log, json.as_deref(), &compare, out, allow_partial)
        }
        Command::Recover { input, output } => recover_log(&input, output),
        Command::Layout { log, scenario, output } => write_layout(&log, scenario.as_deref(), output),
        Command::Noise(a) => {
            rig_processes::noise::main(&load(a.scenario.as_deref())?, &a)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Baseline(a) => {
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
            Ok(ExitCode::SUCCESS)
        }
        Command::Sweep(a) => sweep(a),
        Command::SweepMerge { dir } => sweep_merge(&dir),
        Command::Doctor => {
            print!("{}", rig_machine::doctor::report());
            Ok(ExitCode::SUCCESS)
        }
        Command::Check { scenarios, strict } => Ok(check_files(&scenarios, strict)),
    }
}

/// `rig check`: every file checked and reported (an error does not hide the files after it);
/// exit 2 when any fails. Settings that depend on this machine (a core it does not have) are
/// warnings, the same a run gives.
fn check_files(paths: &[PathBuf], strict: bool) -> ExitCode {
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
        ExitCode::from(2)
    } else {
        ExitCode::SUCCESS
    }
}

fn load(path: Option<&Path>) -> Result<Scenario> {
    let s = match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::from_toml(DEFAULT_SCENARIO, "<built-in default scenario>")?,
    };
    check_plugins(&s, &path.map_or("<built-in default scenario>".to_string(), |p| p.display().to_string()))?;
    Ok(s)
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
fn domain_checks(s: &Scenario, origin: &str, strict: bool, shortened: bool) -> Result<()> {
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
fn sweep_checks(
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

/// A plugin law must be registered in this binary and accept its parameters.
fn check_plugins(s: &Scenario, origin: &str) -> Result<()> {
    rig_sim::check_plugins(s).map_err(|e| anyhow::anyhow!("{origin}: {e}"))
}

/// `rig report` and `rig recover` exit with this when a log is damaged (see the README).
const EXIT_DAMAGED: u8 = 5;

/// A damaged log's error becomes its exit code; any other error stays one.
fn damaged_or(e: anyhow::Error) -> Result<ExitCode> {
    match e.downcast_ref::<report::DamagedLog>() {
        Some(d) => {
            eprintln!("rig: {d}");
            eprintln!(
                "rig: `--allow-partial` reports what could be read (marked partial); `rig recover` rewrites it without the damage"
            );
            Ok(ExitCode::from(EXIT_DAMAGED))
        }
        None => Err(e),
    }
}

/// `rig report`: one log's summary, or runs side by side. A damaged log gives no figures (they
/// would be wrong) unless `allow_partial`, and then they are marked partial.
fn report_log(
    log: Option<PathBuf>,
    json: Option<&Path>,
    compare: &[PathBuf],
    out: Option<PathBuf>,
    allow_partial: bool,
) -> Result<ExitCode> {
    if !compare.is_empty() {
        let out = out.unwrap_or_else(|| PathBuf::from("."));
        let table = match report::compare(compare, &out, allow_partial) {
            Ok(t) => t,
            Err(e) => return damaged_or(e),
        };
        print!("{table}");
        println!("table and plots (compare.md, compare_x.png, compare_pitch_error.png) in {}", out.display());
        return Ok(ExitCode::SUCCESS);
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
    Ok(ExitCode::SUCCESS)
}

/// `rig layout`: the Foxglove / Lichtblick layout of a log (its channels, its scenario's rotor
/// bounds), written beside it unless `-o`.
fn write_layout(log: &Path, scenario: Option<&Path>, output: Option<PathBuf>) -> Result<ExitCode> {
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
    Ok(ExitCode::SUCCESS)
}

/// `rig recover`: the readable part of a log, complete and indexed; exits 5 when it had to drop
/// something (each region named).
fn recover_log(input: &Path, output: Option<PathBuf>) -> Result<ExitCode> {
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
            return Ok(ExitCode::from(EXIT_DAMAGED));
        }
        eprintln!("rig: warning: {damaged}");
        eprintln!("rig: no message or metadata was lost: {} has them all, indexed anew", output.display());
    }
    Ok(ExitCode::SUCCESS)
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

fn role(role: Role, args: ProcessArgs, out: Option<PathBuf>) -> Result<ExitCode> {
    rig_processes::run_role(role, args, out).map_err(|e| e.context(format!("{} process", role.name())))?;
    Ok(rig_processes::common::ended_by_signal().map_or(ExitCode::SUCCESS, |sig| ExitCode::from(128 + sig as u8)))
}

fn run_rig(args: RunArgs) -> Result<ExitCode> {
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
    domain_checks(&scenario, &origin, args.strict, args.duration.is_some())?;
    if args.baseline {
        seconds_arg("--baseline-seconds (seconds per part)", args.baseline_seconds, MAX_BASELINE_SECONDS)?;
    }
    let out_existed = args.out.as_ref().is_some_and(|o| o.exists());
    let out_dir = run_folder(args.out.as_deref(), args.force, &scenario.name)?;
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
    let report = launcher::run(&req).inspect_err(|_| {
        // A run refused before it started leaves no folder behind (only an empty one it made).
        if fresh {
            let _ = std::fs::remove_dir(&req.out_dir);
        }
    })?;
    let mut verdicts_failed = false;
    if let Some(summary) = &report.summary {
        print!("{}", rig_metrics::render::render(summary));
        verdicts_failed = judge(&req.scenario, summary, &args.verdicts)?;
    }
    for f in &report.failures {
        eprintln!("rig: {f}");
    }
    print_layout(&report.out_dir);
    if !report.plots.is_empty() {
        print_plots(Ok(report.plots.clone()));
    }
    println!("run folder: {}", report.out_dir.display());
    let code = report.exit_code();
    Ok(ExitCode::from(if verdicts_failed && matches!(code, 0 | 1) { VERDICT_FAILED } else { code }))
}

/// The longest part of a baseline block, s (`--seconds`, `--baseline-seconds`): an hour.
const MAX_BASELINE_SECONDS: f64 = 3600.0;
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

/// A number of seconds from the command line: finite, > 0 and at most `max`.
fn seconds_arg(flag: &str, x: f64, max: f64) -> Result<f64> {
    if !(x.is_finite() && x > 0.0 && x <= max) {
        anyhow::bail!("{flag}: must be > 0 and at most {max} s (got {x})");
    }
    Ok(x)
}

/// Exit status of a run whose verdicts did not all hold.
const VERDICT_FAILED: u8 = 4;

/// `--golden` and `--junit`, shared by `rig run` and `rig sim`.
#[derive(clap::Args, Default, Clone)]
struct VerdictArgs {
    /// Compare with this golden summary.json within the scenario's `[golden]` tolerances.
    #[arg(long, value_name = "SUMMARY.json")]
    golden: Option<PathBuf>,
    /// Write the verdicts as JUnit XML here.
    #[arg(long, value_name = "FILE.xml")]
    junit: Option<PathBuf>,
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

fn sim(args: SimArgs) -> Result<ExitCode> {
    let (recorded, mut replay) = match &args.schedule_from {
        Some(p) => report::recorded_schedule(p).map(|(s, r)| (Some(s), Some(r)))?,
        None => (None, None),
    };
    let mut scenario = match &recorded {
        Some(s) if args.scenario.is_none() => s.clone(),
        _ => load(args.scenario.as_deref())?,
    };
    if let (Some(d), Some(r), Some(p)) = (args.duration, &recorded, &args.schedule_from)
        && d > r.duration_s
    {
        anyhow::bail!(
            "--duration {d}: the run recorded in {} lasted {} s; a replay cannot fly past its recorded schedule (give at most {})",
            p.display(),
            r.duration_s,
            r.duration_s
        );
    }
    if let Some(d) = args.duration {
        scenario.duration_s = d;
        let origin =
            args.scenario.as_ref().map_or("<built-in default scenario>".to_string(), |p| p.display().to_string());
        scenario = Scenario::from_toml(&scenario.to_toml(), &format!("{origin} (with --duration {d})"))?;
    }
    rig_sim::refuse_external(&scenario).map_err(|e| anyhow::anyhow!("{}: {e}", scenario.name))?;
    domain_checks(
        &scenario,
        &args.scenario.as_ref().map_or(scenario.name.clone(), |p| p.display().to_string()),
        args.strict,
        args.duration.is_some(),
    )?;
    if let Some(note) = rig_processes::noise::ignored_note(&scenario, "rig sim") {
        eprintln!("rig: note: {note}");
    }
    check_plugins(&scenario, &scenario.name.clone())?;
    // `--no-log --json FILE` writes nothing into a run folder: it gets none (unless --out names one).
    let (out_dir, json_path) = match &args.json {
        Some(j) if args.no_log && args.out.is_none() => (None, j.clone()),
        j => {
            let d = run_folder(args.out.as_deref(), args.force, &scenario.name)?;
            let p = j.clone().unwrap_or_else(|| d.join("summary.json"));
            (Some(d), p)
        }
    };

    let started = Instant::now();
    let mut builder = SummaryBuilder::new(&scenario);
    // With a log, the plots: drawn from what the flight hands them, on threads of their own while
    // the log is finished and the summary written, instead of from the log read back.
    let (outcome, logged) = match out_dir.as_ref().filter(|_| !args.no_log) {
        None => (fly(&scenario, replay.take(), &mut builder), None),
        Some(out_dir) => {
            let path = out_dir.join("run.mcap");
            // Never through a link in its place (the folder was emptied of any earlier run).
            let file = rig_contract::files::create_new(&path)?;
            let drawer = plots::Drawer::start(out_dir.clone(), plots::RunSetup::of(&scenario))?;
            let (outcome, log) =
                fly_logged(&scenario, replay.take(), &mut builder, std::io::BufWriter::new(file), Some(&drawer))
                    .map_err(|e| log_write_error(e, &path))?;
            (outcome, Some((log, path, drawer, out_dir)))
        }
    };
    let replay_ended = outcome.schedule_ended.as_ref().map(|why| {
        format!(
            "replay: {why}: stopped at {:.3} s of {} s (the summary covers the recorded part only)",
            outcome.end_ns as f64 * 1e-9,
            scenario.duration_s
        )
    });
    let mut summary = builder.finish(&outcome.into());
    let elapsed = started.elapsed().as_secs_f64();
    summary.wall = Some(Wall { elapsed_s: elapsed, real_time_factor: summary.duration_s / elapsed.max(1e-12) });

    let json = serde_json::to_string_pretty(&summary).context("cannot encode the summary")? + "\n";
    let logged = match logged {
        Some((log, path, drawer, out_dir)) => {
            let layout = run_layout(&scenario, log.channels(), out_dir)?;
            let files = rig_recorder::RunFiles { scenario: &scenario.to_toml(), summary: &json, layout: &layout };
            log.finish_run(&files).map_err(|e| log_write_error(e, &path))?;
            Some((path, drawer, out_dir))
        }
        None => None,
    };
    rig_contract::files::replace_file(&json_path, json.as_bytes())
        .with_context(|| format!("cannot write the summary to {}", json_path.display()))?;
    print!("{}", rig_metrics::render::render(&summary));
    if let Some(note) = &replay_ended {
        println!("{note}");
        eprintln!("rig: {note}");
    }
    let verdicts_failed = judge(&scenario, &summary, &args.verdicts)?;
    if let Some((p, drawer, out_dir)) = logged {
        println!("log: {}", p.display());
        print_layout(out_dir);
        print_plots(drawer.finish());
    }
    println!("summary: {}", json_path.display());
    Ok(if verdicts_failed {
        ExitCode::from(VERDICT_FAILED)
    } else if summary.divergence.is_some() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// The run's layout, written into its folder: for the channels the log has.
fn run_layout(scenario: &Scenario, channels: &[(String, String)], out_dir: &Path) -> Result<String> {
    let text = serde_json::to_string_pretty(&rig_analysis::layout::for_run(scenario, channels))? + "\n";
    let path = out_dir.join(rig_analysis::layout::LAYOUT_FILE);
    rig_contract::files::replace_file(&path, text.as_bytes())
        .with_context(|| format!("cannot write the layout {}", path.display()))?;
    Ok(text)
}

/// Flies with a log written to `w`: the same channels and schemas as a rig run, on sim time from
/// now; the plots' data goes to `drawer` as the flight ends; the log is left open for the run's
/// files ([`McapSink::finish_run`]). The first write that failed is the error (not a later write
/// the writer then refused).
fn fly_logged<W: std::io::Write + Send + 'static>(
    scenario: &Scenario,
    schedule: Option<report::Replay>,
    builder: &mut SummaryBuilder,
    w: W,
    drawer: Option<&plots::Drawer>,
) -> Result<(rig_sim::Outcome, McapSink<W>), rig_recorder::RecordError> {
    let start_utc_ns =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    // The MCAP framing and zstd in a thread beside the flight (the messages' own encoding stays
    // here): most of a logged run's time was those two after each message.
    let mut log = McapSink::with_writer_thread(w, TimeBase::Sim { start_utc_ns })?
        .with_scene(rig_recorder::scene::Scene::for_scenario(scenario))
        .with_log(&scenario.log);
    log.metadata(report::RUN_METADATA, report::run_metadata(scenario, "sim", "sim"))?;
    log.metadata(report::NOISE_METADATA, report::noise_metadata(scenario))?;
    // The run's log panel says what flew, as a rig run's events do.
    log.log(2, &format!("rig sim: scenario `{}`, {} s", scenario.name, scenario.duration_s))?;
    let mut data = plots::PlotData::default();
    let taken = &mut rig_contract::sink::Tee(builder, &mut data);
    let outcome = fly(scenario, schedule, &mut rig_contract::sink::Tee(taken, &mut log));
    if let Some(d) = drawer {
        d.begin(data);
    }
    if let Some(e) = log.take_error() {
        return Err(e);
    }
    if let Some(d) = &outcome.divergence {
        let h = rig_contract::msg::Header { seq: 0, sim_time_ns: d.at_ns, mono_time_ns: 0 };
        log.run_event(&rig_contract::msg::RunEvent::new(
            h,
            Role::Plant,
            rig_contract::msg::event_kind::DIVERGED,
            3,
            &d.reason,
        ));
    }
    log.metadata(report::END_METADATA, report::end_metadata(&outcome.clone().into()))?;
    Ok((outcome, log))
}

/// A failed write of the log at `path`, naming it, and saying so plainly when the disk is full.
fn log_write_error(e: rig_recorder::RecordError, path: &Path) -> anyhow::Error {
    let full = std::iter::successors(Some(&e as &dyn std::error::Error), |e| e.source())
        .filter_map(|e| e.downcast_ref::<std::io::Error>())
        .any(|io| io.kind() == std::io::ErrorKind::StorageFull);
    let what = if full {
        format!(
            "cannot write the log {}: the disk is full (ENOSPC); free space or choose another --out (the summary is not written either)",
            path.display()
        )
    } else {
        format!("cannot write the log {}", path.display())
    };
    anyhow::Error::new(e).context(what)
}

/// Flies on the scenario's periodic schedule, or on a recorded one.
fn fly(
    s: &Scenario,
    schedule: Option<report::Replay>,
    sink: &mut dyn rig_contract::sink::MessageSink,
) -> rig_sim::Outcome {
    match schedule {
        Some(r) => Simulation::with_schedule(s, r).run(sink),
        None => {
            let mut sim = Simulation::new(s);
            let outcome = sim.run(sink);
            for (name, id) in [("position", LoopId::Position), ("attitude", LoopId::Attitude)] {
                if let Some(st) = sim.schedule().stats(id) {
                    eprintln!(
                        "injected into the {name} loop: {} of {} cycles dropped, {} skipped, {} stale, {} delayed; {} deadline misses",
                        st.dropped, st.cycles, st.skipped, st.stale, st.delayed, st.deadline_misses
                    );
                }
            }
            outcome
        }
    }
}

/// The run's folder, created: `--out` (refused when it holds a run, unless `--force`), or a new
/// `runs/<UTC time>-<name>` no other run has.
fn run_folder(out: Option<&Path>, force: bool, name: &str) -> Result<PathBuf> {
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
    let (y, m, day) = civil_from_days(d as i64);
    let safe: String =
        name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
    PathBuf::from("runs").join(format!("{y:04}{m:02}{day:02}T{:02}{:02}{:02}Z-{safe}", s / 3600, s / 60 % 60, s % 60))
}

/// Days since 1970-01-01 to a civil date (Howard Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

// ---------------------------------------------------------------------------------------------
// Argument parsing.

/// Real-time hardware-in-the-loop style test rig for quadrotor flight controllers.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Fly a scenario on the rig: plant, attitude and position loops and the recorder as separate
    /// processes over shared memory (the default command).
    Run(RunArgs),
    /// Fly a scenario in one process on its explicit schedule, as fast as the CPU allows.
    Sim(SimArgs),
    /// What this machine allows for real-time runs, and what to change.
    Doctor,
    /// The machine's floor in the rig's conditions: wake latency on each loop's core at its
    /// priority and period (and cyclictest's), event round trips, the bare iceoryx2 channel.
    Baseline(BaselineArgs),
    /// Burn CPU as the scenario's [[noise.cpu]] entries say (`rig run` starts it in realtime mode).
    Noise(rig_processes::noise::NoiseArgs),
    /// A run's summary from its log alone (the estimators the run used live).
    Report {
        /// The run's run.mcap.
        #[arg(required_unless_present = "compare")]
        log: Option<PathBuf>,
        /// Also write the summary as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Put runs side by side instead: a table and overlaid plots.
        #[arg(long, num_args = 2.., value_name = "RUN.mcap")]
        compare: Vec<PathBuf>,
        /// With --compare: where the table and plots go (default: the current folder).
        #[arg(short = 'o', long)]
        out: Option<PathBuf>,
        /// Report a damaged log anyway, from what could be read (marked partial; exit 0).
        #[arg(long)]
        allow_partial: bool,
    },
    /// Rewrite a log whose recorder was killed, or a damaged one without its damaged chunks, as
    /// a complete, indexed file (exit 5 when something had to be dropped).
    Recover {
        /// The unfinished or damaged run.mcap.
        input: PathBuf,
        /// Where to write it (default: <input>.recovered.mcap).
        #[arg(short = 'o', long = "out", visible_alias = "output", value_name = "FILE")]
        output: Option<PathBuf>,
    },
    /// Write the Foxglove / Lichtblick layout of a log: panels for the topics it has, the rotor
    /// bounds of its scenario (runs write theirs as layout.json in their folder).
    Layout {
        /// The run's run.mcap.
        log: PathBuf,
        /// The scenario (default: the one the log carries).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Where to write it (default: layout.json beside the log).
        #[arg(short = 'o', long = "out", visible_alias = "output", value_name = "FILE")]
        output: Option<PathBuf>,
    },
    /// The plant process (started by `rig run`; can be started by hand with a run's id).
    Plant(ProcessArgs),
    /// The attitude-loop process.
    AttitudeCtl(ProcessArgs),
    /// The position-loop process.
    PositionCtl(ProcessArgs),
    /// The recorder process.
    Recorder(rig_processes::recorder::RecorderArgs),
    /// The bridge to a remote role (started by `rig run --remote`).
    Bridge(rig_processes::bridge::BridgeArgs),
    /// Run a role of a run on this host: connect to the simulator host's bridge, check the run,
    /// start the role here and bridge its topics (`rig run --remote attitude` prints the command).
    Join(rig_processes::bridge::JoinArgs),
    /// Fly a matrix of runs (controllers x noise levels x uncertainty cases x seeds) and write its
    /// table and plots.
    Sweep(SweepArgs),
    /// Merge the shards of a sharded sweep (`rig sweep FILE --shard K/N --out DIR`) into DIR: the
    /// latest complete attempt of each, checked to be the whole sweep once; writes what the
    /// unsharded sweep writes, or names what is missing and writes nothing.
    SweepMerge {
        /// The sweep folder the shards wrote into (their --out).
        dir: PathBuf,
    },
    /// Check scenario files without running them.
    Check {
        /// Scenario files.
        #[arg(required = true)]
        scenarios: Vec<PathBuf>,
        /// Warnings (values that are legal but probably a mistake) are errors too.
        #[arg(long)]
        strict: bool,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scenario file (TOML). Default: the built-in default scenario (scenarios/default.toml).
    scenario: Option<PathBuf>,
    /// `realtime` (wall clock) or `lockstep` (bit for bit `rig sim`); overrides the scenario's.
    #[arg(long, value_parser = parse_mode)]
    mode: Option<RunMode>,
    /// Simulated duration, s; overrides the scenario's.
    #[arg(long)]
    duration: Option<f64>,
    /// Run folder (default: runs/<UTC time>-<scenario name>, a new one for every run); refused
    /// when it holds a run already, unless --force.
    #[arg(short = 'o', long)]
    out: Option<PathBuf>,
    /// With --out: write into the folder even if it holds a run already (its files are replaced).
    #[arg(long)]
    force: bool,
    /// Also write the JSON summary here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Run id (default: a fresh one).
    #[arg(long)]
    run_id: Option<String>,
    /// Start the processes from this folder's rig-plant, rig-attitude-ctl, ... instead of this
    /// executable's subcommands.
    #[arg(long)]
    process_bin: Option<PathBuf>,
    #[command(flatten)]
    verdicts: VerdictArgs,
    /// Leave this loop (`attitude` or `position`) to a process you start yourself with the run's
    /// id and scenario (docs/contract.md); repeatable.
    #[arg(long, value_parser = parse_external, value_name = "LOOP")]
    external: Vec<Role>,
    /// Start the external loop's process yourself no more: the rig starts PROGRAM ARGS... (an
    /// argv, no shell) with `--run-id ID --scenario FILE` appended and RIG_RUN_ID / RIG_SCENARIO
    /// set, on the loop's core and priority, keeps its output in RUN_DIR/external-<loop>.log and
    /// supervises it. Must come last: everything after it is the command.
    #[arg(long, num_args = 1.., allow_hyphen_values = true, value_name = "PROGRAM ARGS")]
    external_cmd: Vec<String>,
    /// How long to wait for an external process, s: to join, and in lockstep for each answer
    /// (default: the scenario's `[external] timeout_s`, 120).
    #[arg(long, value_name = "S")]
    external_timeout: Option<f64>,
    /// Leave this loop (`attitude`) to another host, which joins with `rig join`: the run starts
    /// everything else plus a bridge on the scenario's `[remote] listen` endpoint and waits.
    #[arg(long, value_parser = parse_remote, value_name = "LOOP")]
    remote: Option<Role>,
    /// Measure the machine's floor (as `rig baseline`) in a block before the flight and one
    /// after; the log and the summary get it and each loop's wake latency as a ratio to it.
    #[arg(long)]
    baseline: bool,
    /// Refuse to run on a warning of `rig check` (a value that is legal but probably a mistake).
    #[arg(long)]
    strict: bool,
    /// With --baseline: seconds per part of each block.
    #[arg(long, default_value_t = 3.0, requires = "baseline")]
    baseline_seconds: f64,
    /// Serve the run live to Foxglove (its WebSocket protocol) on ADDR, 127.0.0.1:8765 if none
    /// is given (this machine only: pass 0.0.0.0:PORT to serve other machines); port 0 lets the
    /// kernel choose. The same topics as run.mcap; the server drops messages rather than slow
    /// the loops. Put it after the scenario (`rig run SCENARIO --live`) or write `--live=ADDR`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, value_parser = parse_live,
          default_missing_value = rig_processes::live_view::DEFAULT_ADDR)]
    live: Option<std::net::SocketAddr>,
}

impl RunArgs {
    /// What `rig run` with no arguments means (the bare `rig`, the README's main command): clap's
    /// own defaults, never `Default`'s zeros (a zero `--external-timeout` is refused).
    fn defaults() -> Self {
        #[derive(Parser)]
        struct Bare {
            #[command(flatten)]
            run: RunArgs,
        }
        Bare::parse_from(["rig"]).run
    }
}

#[derive(clap::Args)]
struct BaselineArgs {
    /// Scenario file (TOML) whose placement, periods and PM QoS setting to measure. Default: the
    /// built-in default scenario.
    scenario: Option<PathBuf>,
    /// Seconds per part (each round of wake probes, of cyclictest, each round trip, the channel).
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Also write the result as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

fn parse_external(s: &str) -> Result<Role, String> {
    match s {
        "attitude" | "attitude-ctl" => Ok(Role::Attitude),
        "position" | "position-ctl" => Ok(Role::Position),
        other => Err(format!("`{other}` cannot be external: use attitude or position")),
    }
}

fn parse_remote(s: &str) -> Result<Role, String> {
    match s {
        "attitude" | "attitude-ctl" => Ok(Role::Attitude),
        other => Err(format!("`{other}` cannot run on another host: only attitude can, for now")),
    }
}

/// An address; a scenario file that follows a bare `--live` gets a hint instead.
fn parse_live(s: &str) -> Result<std::net::SocketAddr, String> {
    s.parse().map_err(|_| {
        if s.ends_with(".toml") || Path::new(s).is_file() {
            format!(
                "`{s}` is not an address: --live takes an optional ADDR (default {}), so put the scenario first (`rig run {s} --live`)",
                rig_processes::live_view::DEFAULT_ADDR
            )
        } else {
            format!("`{s}` is not an address: use HOST:PORT with a numeric host, e.g. 127.0.0.1:8765 or [::1]:8765")
        }
    })
}

fn parse_mode(s: &str) -> Result<RunMode, String> {
    match s {
        "realtime" => Ok(RunMode::Realtime),
        "lockstep" => Ok(RunMode::Lockstep),
        other => Err(format!("`{other}` is not a mode: use realtime or lockstep")),
    }
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct SweepArgs {
    #[command(subcommand)]
    action: Option<SweepAction>,
    /// The sweep file (TOML): see `sweeps/` and README#sweeps (a file named `status`: `./status`).
    #[arg(required = true)]
    sweep: Option<PathBuf>,
    /// Output folder (default: runs/<UTC time>-sweep-<name>, a new one for every sweep); refused
    /// when it holds a sweep or a run already, unless --force.
    #[arg(short = 'o', long)]
    out: Option<PathBuf>,
    /// With --out: write into the folder even if it holds a run already (its files are replaced).
    #[arg(long)]
    force: bool,
    /// Runs in flight at once (default: the file's `jobs`, 0 = one per core; realtime: always 1).
    #[arg(long)]
    jobs: Option<usize>,
    /// Refuse to run on a warning of `rig check` (a value that is legal but probably a mistake).
    #[arg(long)]
    strict: bool,
    /// `sim`, `lockstep` or `realtime`; overrides the file's.
    #[arg(long, value_parser = parse_sweep_mode)]
    mode: Option<rig_sweep::SweepMode>,
    /// Simulated duration of every run, s; overrides the file's.
    #[arg(long)]
    duration: Option<f64>,
    /// Write every run's verdicts as JUnit XML here (a test suite per run).
    #[arg(long, value_name = "FILE.xml")]
    junit: Option<PathBuf>,
    /// Fly only shard K of N (cells K, K+N, K+2N, ...) into DIR/shards/K-of-N/attempt-A/ (needs
    /// --out DIR, shared by all shards); `rig sweep-merge DIR` assembles the sweep.
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    shard: Option<rig_sweep::shards::ShardSpec>,
    /// With --shard: rig runs (lockstep, realtime) write their folders under this folder
    /// (node-local storage), copied into the shard's runs/ at the end.
    #[arg(long, value_name = "DIR")]
    scratch: Option<PathBuf>,
    /// Run the sweep as a Slurm job array, one task per shard, and a merge job after it (needs
    /// --out on storage every node sees; docs/slurm.md).
    #[arg(long, requires = "shards")]
    slurm: bool,
    /// With --slurm: shards (array tasks).
    #[arg(long, value_name = "N")]
    shards: Option<usize>,
    /// With --slurm: array tasks running at once (`%M`; default: all).
    #[arg(long, value_name = "M")]
    max_parallel: Option<usize>,
    /// With --slurm: the partition (`#SBATCH --partition`).
    #[arg(long)]
    partition: Option<String>,
    /// With --slurm: the account (`#SBATCH --account`).
    #[arg(long)]
    account: Option<String>,
    /// With --slurm: each task's time limit, as sbatch takes it (`30`, `1:30:00`, `2-12`).
    #[arg(long, value_name = "LIMIT")]
    time: Option<String>,
    /// With --slurm: CPUs per task (sim, lockstep; default: one per run in flight).
    #[arg(long, value_name = "C")]
    cpus_per_task: Option<usize>,
    /// With --slurm: another `#SBATCH` line for both jobs (`--sbatch=--qos=long`); repeatable.
    #[arg(long = "sbatch", value_name = "LINE", allow_hyphen_values = true)]
    sbatch: Vec<String>,
    /// With --slurm: write and print the batch scripts, submit nothing.
    #[arg(long, requires = "slurm")]
    dry_run: bool,
}

#[derive(clap::Subcommand)]
enum SweepAction {
    /// Each shard of a sharded sweep done, running, pending, failed or missing, from its folder
    /// and (after --slurm) from squeue/scontrol.
    Status {
        /// The sweep folder (the shards' --out).
        dir: PathBuf,
    },
}

/// The sweep file (clap requires it unless `status` was given).
fn sweep_file(a: &SweepArgs) -> Result<&Path> {
    a.sweep.as_deref().context("give the sweep file: rig sweep FILE.toml")
}

fn parse_shard(s: &str) -> Result<rig_sweep::shards::ShardSpec, String> {
    s.parse()
}

fn parse_sweep_mode(s: &str) -> Result<rig_sweep::SweepMode, String> {
    match s {
        "sim" => Ok(rig_sweep::SweepMode::Sim),
        "lockstep" => Ok(rig_sweep::SweepMode::Lockstep),
        "realtime" => Ok(rig_sweep::SweepMode::Realtime),
        other => Err(format!("`{other}` is not a sweep mode: use sim, lockstep or realtime")),
    }
}

fn sweep(a: SweepArgs) -> Result<ExitCode> {
    if let Some(SweepAction::Status { dir }) = &a.action {
        let s = rig_sweep::status::status(dir, &rig_sweep::slurm::Client::default())?;
        print!("{}", rig_sweep::status::render(dir, &s));
        return Ok(ExitCode::SUCCESS);
    }
    let slurm_only = [
        ("--shards", a.shards.is_some()),
        ("--max-parallel", a.max_parallel.is_some()),
        ("--partition", a.partition.is_some()),
        ("--account", a.account.is_some()),
        ("--time", a.time.is_some()),
        ("--cpus-per-task", a.cpus_per_task.is_some()),
        ("--sbatch", !a.sbatch.is_empty()),
    ];
    if a.slurm {
        return sweep_slurm(a);
    }
    if let Some((flag, _)) = slurm_only.iter().find(|(_, given)| *given) {
        anyhow::bail!("{flag} goes with --slurm (a sweep submitted as a Slurm job array)");
    }
    if let Some(spec) = a.shard {
        return sweep_shard(a, spec);
    }
    if a.scratch.is_some() {
        anyhow::bail!(
            "--scratch goes with --shard (a shard's rig runs on node-local storage); a sweep writes its runs into --out"
        );
    }
    let name = sweep_checks(sweep_file(&a)?, a.mode, a.duration, a.strict)?.file.name;
    if let Some(out) = &a.out {
        rig_sweep::refuse_shards(out)?;
    }
    let out_dir = run_folder(a.out.as_deref(), a.force, &format!("sweep-{name}"))?;
    let opts = rig_sweep::SweepOptions { out_dir: out_dir.clone(), jobs: a.jobs, mode: a.mode, duration_s: a.duration };
    // The first Ctrl-C starts no new run and lets those in flight finish; the second stops them.
    rig_runtime::signal::install();
    rig_runtime::signal::stop_after(2);
    say_when_interrupted();
    let o = rig_sweep::sweep(sweep_file(&a)?, &opts, &|| rig_runtime::signal::signals_received() > 0)?;
    print!("{}", o.table_md);
    println!(
        "\n{} runs in {:.1} s ({:.2} runs/s, {} at a time): {} diverged, {} failed{}",
        o.runs,
        o.elapsed_s,
        o.throughput,
        o.jobs,
        o.diverged,
        o.failed,
        if o.interrupted {
            format!(
                "; interrupted: the table has the {} runs made so far{}",
                o.runs - o.aborted,
                if o.aborted > 0 {
                    format!(" and {} stopped in flight (status interrupted)", o.aborted)
                } else {
                    String::new()
                }
            )
        } else {
            String::new()
        }
    );
    for f in &o.files {
        println!("wrote {}", f.display());
    }
    if !o.checks.is_empty() {
        println!("verdicts: {} of {} runs failed one (column verdicts_failed of runs.csv)", o.verdicts_failed, o.runs);
    }
    if let Some(path) = &a.junit {
        rig_contract::files::replace_file(
            path,
            rig_metrics::verdict::junit(&format!("rig sweep {name}"), &o.checks).as_bytes(),
        )
        .with_context(|| format!("cannot write {}", path.display()))?;
        println!("junit: {}", path.display());
    }
    Ok(sweep_exit(&o))
}

/// `rig sweep FILE --slurm --shards N --out DIR`: the job array and its merge job, submitted (or
/// printed with --dry-run).
fn sweep_slurm(a: SweepArgs) -> Result<ExitCode> {
    let file = sweep_file(&a)?;
    let Some(out) = a.out.as_deref() else {
        anyhow::bail!(
            "--slurm needs --out DIR on storage every node sees (the tasks write their shards there, the merge job reads them)"
        );
    };
    if a.shard.is_some() || a.scratch.is_some() {
        anyhow::bail!("--shard and --scratch are the array tasks' own: --slurm writes them into the batch script");
    }
    sweep_checks(file, a.mode, a.duration, a.strict)?;
    let shards = a.shards.unwrap_or(1);
    let opts = rig_sweep::slurm::SlurmOptions {
        shards,
        max_parallel: a.max_parallel.unwrap_or(shards),
        partition: a.partition.clone(),
        account: a.account.clone(),
        time_limit: a.time.clone(),
        extra_sbatch: a.sbatch.clone(),
        dry_run: a.dry_run,
        mode: a.mode,
        jobs: a.jobs,
        duration_s: a.duration,
        cpus_per_task: a.cpus_per_task,
    };
    let rig = std::env::current_exe().context("cannot tell which executable this is (the tasks must run it)")?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create the sweep folder {}", out.display()))?;
    let plan = rig_sweep::slurm::Plan::new(&opts, file, out, &rig)?;
    if a.dry_run {
        let (array, merge) = rig_sweep::slurm::write_files(&plan)?;
        for p in [&array, &merge] {
            println!("# {}", p.display());
            print!("{}", std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?);
            println!();
        }
        println!("not submitted (--dry-run): sbatch --parsable {}", array.display());
        println!("then: sbatch --parsable --dependency=afterany:<array job id> {}", merge.display());
        return Ok(ExitCode::SUCCESS);
    }
    let jobs = rig_sweep::slurm::submit(&rig_sweep::slurm::Client::default(), &plan)?;
    println!(
        "submitted `{}`: {} runs as array job {} ({} tasks, {} at once), merge job {} after it",
        plan.name, plan.runs, jobs.array_job_id, plan.shards, plan.max_parallel, jobs.merge_job_id
    );
    println!("status: rig sweep status {}", plan.out.display());
    println!("scripts and Slurm's logs: {}", rig_sweep::slurm::slurm_dir(&plan.out).display());
    Ok(ExitCode::SUCCESS)
}

/// `rig sweep FILE --shard K/N --out DIR`: one shard's runs, its own share of the table.
fn sweep_shard(a: SweepArgs, spec: rig_sweep::shards::ShardSpec) -> Result<ExitCode> {
    let Some(out) = a.out.clone() else {
        anyhow::bail!(
            "--shard {}/{} needs --out DIR: every shard of a sweep writes into the same DIR (DIR/shards/K-of-N/), \
             where `rig sweep-merge DIR` finds them; a default folder would be a new one per shard",
            spec.k,
            spec.n
        );
    };
    if a.force {
        anyhow::bail!(
            "--force does nothing with --shard: a shard never writes over one (a re-run is a new attempt folder)"
        );
    }
    let name = sweep_checks(sweep_file(&a)?, a.mode, a.duration, a.strict)?.file.name;
    let opts = rig_sweep::SweepOptions { out_dir: out.clone(), jobs: a.jobs, mode: a.mode, duration_s: a.duration };
    rig_runtime::signal::install();
    rig_runtime::signal::stop_after(2);
    say_when_interrupted();
    let s = rig_sweep::shards::run_shard(sweep_file(&a)?, &opts, spec, a.scratch.as_deref(), &|| {
        rig_runtime::signal::signals_received() > 0
    })?;
    let o = &s.sweep;
    print!("{}", o.table_md);
    println!(
        "\nshard {spec} (attempt {}): {} of the sweep's {} runs in {:.1} s ({:.2} runs/s, {} at a time): {} diverged, {} failed{}",
        s.attempt,
        o.runs,
        s.total_cells,
        o.elapsed_s,
        o.throughput,
        o.jobs,
        o.diverged,
        o.failed,
        if o.interrupted { "; interrupted: this attempt is incomplete, run the shard again" } else { "" }
    );
    println!("wrote {}", s.attempt_dir.display());
    println!("merge the shards, once all {} are done: rig sweep-merge {}", spec.n, out.display());
    if let Some(path) = &a.junit {
        rig_contract::files::replace_file(
            path,
            rig_metrics::verdict::junit(&format!("rig sweep {name} shard {spec}"), &o.checks).as_bytes(),
        )
        .with_context(|| format!("cannot write {}", path.display()))?;
        println!("junit: {}", path.display());
    }
    Ok(sweep_exit(o))
}

/// `rig sweep-merge DIR`.
fn sweep_merge(dir: &Path) -> Result<ExitCode> {
    let m = rig_sweep::shards::merge(dir)?;
    for n in &m.notes {
        eprintln!("rig sweep-merge: {n}");
    }
    let o = &m.sweep;
    print!("{}", o.table_md);
    println!(
        "\nmerged {} runs of sweep `{}` from {} shards: {} diverged, {} failed",
        o.runs, m.record.sweep, m.shards, o.diverged, o.failed
    );
    for r in &m.failed_runs {
        println!("run {} (shard {}) failed: {}", r.name, r.shard, r.error);
    }
    for f in &o.files {
        println!("wrote {}", f.display());
    }
    if !o.checks.is_empty() {
        println!("verdicts: {} of {} runs failed one (column verdicts_failed of runs.csv)", o.verdicts_failed, o.runs);
    }
    // Failed runs are rows of the merged sweep, not a failed merge: the shards said so already.
    Ok(ExitCode::SUCCESS)
}

fn sweep_exit(o: &rig_sweep::SweepOutcome) -> ExitCode {
    if o.interrupted {
        ExitCode::from(130)
    } else if o.failed > 0 {
        ExitCode::from(3)
    } else if o.verdicts_failed > 0 {
        ExitCode::from(VERDICT_FAILED)
    } else {
        ExitCode::SUCCESS
    }
}

/// Says, when it happens, what the first and the second Ctrl-C of a sweep do.
fn say_when_interrupted() {
    use rig_runtime::signal::signals_received;
    std::thread::spawn(|| {
        for (n, what) in [
            (1, "interrupted: no new run starts; the runs in flight finish and are kept (Ctrl-C again to stop them)"),
            (2, "interrupted again: stopping the rig runs in flight"),
        ] {
            while signals_received() < n {
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            eprintln!("rig sweep: {what}");
        }
    });
}

#[derive(clap::Args, Default)]
struct SimArgs {
    /// Scenario file (TOML). Default: the built-in default scenario (scenarios/default.toml).
    scenario: Option<PathBuf>,
    /// Run folder for the summary (default: runs/<UTC time>-<scenario name>, a new one for every
    /// run); refused when it holds a run already, unless --force.
    #[arg(short = 'o', long)]
    out: Option<PathBuf>,
    /// With --out: write into the folder even if it holds a run already (its files are replaced).
    #[arg(long)]
    force: bool,
    /// Write the JSON summary here instead of <run folder>/summary.json.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Do not write run.mcap (the summary only).
    #[arg(long)]
    no_log: bool,
    /// Refuse to run on a warning of `rig check` (a value that is legal but probably a mistake).
    #[arg(long)]
    strict: bool,
    /// Simulated duration, s; overrides the scenario's.
    #[arg(long)]
    duration: Option<f64>,
    /// Timing replay: fly the schedule a recorded run had (when each command was computed and
    /// took effect), with that run's scenario, to reproduce its trajectory deterministically.
    #[arg(long, value_name = "RUN.mcap")]
    schedule_from: Option<PathBuf>,
    #[command(flatten)]
    verdicts: VerdictArgs,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disk that fills after `room` bytes.
    struct FullAfter {
        room: usize,
    }

    impl std::io::Write for FullAfter {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if buf.len() > self.room {
                return Err(std::io::Error::from(std::io::ErrorKind::StorageFull));
            }
            self.room -= buf.len();
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// A disk with room for anything, counting what it was given.
    #[derive(Clone, Default)]
    struct Counting(std::sync::Arc<std::sync::atomic::AtomicUsize>);

    impl std::io::Write for Counting {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.fetch_add(buf.len(), std::sync::atomic::Ordering::Relaxed);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// The whole of `rig sim`'s logging, the run's files included.
    fn log_run<W: std::io::Write + Send + 'static>(s: &Scenario, w: W) -> Result<(), rig_recorder::RecordError> {
        let (_, log) = fly_logged(s, None, &mut SummaryBuilder::new(s), w, None)?;
        log.finish_run(&rig_recorder::RunFiles { scenario: &s.to_toml(), summary: "{}", layout: "{}" }).map(|_| ())
    }

    #[test]
    fn a_disk_that_fills_during_a_sim_names_enospc_and_the_log() {
        let s = Scenario::from_toml(&DEFAULT_SCENARIO.replace("duration_s = 10.0", "duration_s = 2.0"), "d").unwrap();
        // The whole log's size (it varies by a few bytes: host name, wall times), then room on
        // the disk at the header, in the first chunks, halfway and near the end.
        let whole = Counting::default();
        log_run(&s, whole.clone()).unwrap();
        let n = whole.0.load(std::sync::atomic::Ordering::Relaxed);
        for room in [0, 4096, n / 2, n * 9 / 10] {
            let e = log_run(&s, FullAfter { room }).expect_err("the disk is full");
            let text = format!("{:#}", log_write_error(e, Path::new("runs/x/run.mcap")));
            assert!(text.contains("runs/x/run.mcap") && text.contains("ENOSPC"), "{room}: {text}");
            assert!(!text.contains("attempted another write"), "{room}: {text}");
        }
    }

    #[test]
    fn the_bare_command_is_rig_run_with_its_documented_defaults() {
        // Regression (issue 12's session): `rig` alone refused its own default timeout.
        let a = RunArgs::defaults();
        assert_eq!(a.external_timeout, None);
        assert!(a.external_cmd.is_empty());
        assert!(a.scenario.is_none() && a.mode.is_none() && a.out.is_none() && !a.force && !a.baseline);
    }
}
