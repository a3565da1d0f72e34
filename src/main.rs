//! `rig`: the command users run. A thin shell over the libraries: parse, load, run, report.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use rig_contract::scenario::Scenario;
use rig_metrics::{Summary, SummaryBuilder, Wall};
use rig_sim::Simulation;

/// The scenario `rig sim` runs when given none (the same file as `scenarios/default.toml`).
const DEFAULT_SCENARIO: &str = include_str!("../scenarios/default.toml");

fn main() -> ExitCode {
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
    match cli.command.unwrap_or(Command::Sim(SimArgs::default())) {
        Command::Sim(args) => sim(args),
        Command::Check { scenarios } => {
            for path in &scenarios {
                Scenario::load(path)?;
                println!("{}: ok", path.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn load(path: Option<&Path>) -> Result<Scenario> {
    Ok(match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::from_toml(DEFAULT_SCENARIO, "<built-in default scenario>")?,
    })
}

fn sim(args: SimArgs) -> Result<ExitCode> {
    let scenario = load(args.scenario.as_deref())?;
    let out_dir = args.out.clone().unwrap_or_else(|| default_run_dir(&scenario.name));
    std::fs::create_dir_all(&out_dir).with_context(|| format!("cannot create the run folder {}", out_dir.display()))?;
    let json_path = args.json.clone().unwrap_or_else(|| out_dir.join("summary.json"));

    let started = Instant::now();
    let mut builder = SummaryBuilder::new(&scenario);
    let outcome = Simulation::new(&scenario).run(&mut builder);
    let elapsed = started.elapsed().as_secs_f64();
    let mut summary = builder.finish(&outcome.into());
    summary.wall = Some(Wall { elapsed_s: elapsed, real_time_factor: summary.duration_s / elapsed.max(1e-12) });

    let json = serde_json::to_string_pretty(&summary).context("cannot encode the summary")?;
    std::fs::write(&json_path, json + "\n")
        .with_context(|| format!("cannot write the summary to {}", json_path.display()))?;
    print_summary(&summary);
    println!("summary: {}", json_path.display());
    Ok(if summary.divergence.is_some() { ExitCode::from(1) } else { ExitCode::SUCCESS })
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

fn opt(v: Option<f64>, scale: f64, unit: &str) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{:.3}{unit}", v * scale))
}

fn print_summary(s: &Summary) {
    println!(
        "{}: {} plant, attitude {}{}, {:.2} s simulated",
        s.scenario,
        s.plant,
        s.attitude_law,
        s.position_law.map_or(String::new(), |p| format!(", position {p}, altitude {}", s.altitude_law.unwrap_or("-"))),
        s.duration_s
    );
    println!(
        "{:<6} {:>10} {:>10} {:>10} {:>12} {:>12}",
        "axis", "rise", "settle", "overshoot", "ss error", "rms error"
    );
    for (name, a) in &s.axes {
        println!(
            "{:<6} {:>10} {:>10} {:>10} {:>12.6} {:>12.6}",
            name,
            opt(a.rise_time_s, 1.0, " s"),
            opt(a.settling_time_s, 1.0, " s"),
            opt(a.overshoot_pct, 1.0, " %"),
            a.steady_state_error,
            a.rms_error
        );
    }
    let sat = &s.saturation;
    println!(
        "rotor saturation: {:.3} s ({:.2} % of the run), longest {:.3} s",
        sat.total_time_s,
        100.0 * sat.share,
        sat.longest_episode_s
    );
    if !s.chattering.rotor_cmd_diff_rms_rpm.is_empty() {
        let r: Vec<String> = s.chattering.rotor_cmd_diff_rms_rpm.iter().map(|v| format!("{v:.1}")).collect();
        println!("chattering: rotor command first-difference RMS [{}] RPM", r.join(", "));
    }
    let z: Vec<String> = s.chattering.surface_zero_crossings_per_s.iter().map(|(k, v)| format!("{k} {v:.1}")).collect();
    if !z.is_empty() {
        println!("sliding-surface zero crossings per s: {}", z.join(", "));
    }
    if s.rejected_commands > 0 {
        println!("rejected non-finite commands: {}", s.rejected_commands);
    }
    match &s.divergence {
        Some(d) => println!("DIVERGED at {:.3} s: {}", d.at_s, d.reason),
        None => println!("no divergence"),
    }
    if let Some(w) = &s.wall {
        println!("wall time {:.3} s, {:.0}x real time", w.elapsed_s, w.real_time_factor);
    }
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
    /// Fly a scenario in one process on its explicit schedule, as fast as the CPU allows.
    Sim(SimArgs),
    /// Check scenario files without running them.
    Check {
        /// Scenario files.
        #[arg(required = true)]
        scenarios: Vec<PathBuf>,
    },
}

#[derive(clap::Args, Default)]
struct SimArgs {
    /// Scenario file (TOML). Default: the built-in default scenario (scenarios/default.toml).
    scenario: Option<PathBuf>,
    /// Run folder for the summary (default: runs/<UTC time>-<scenario name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write the JSON summary here instead of <run folder>/summary.json.
    #[arg(long)]
    json: Option<PathBuf>,
}
