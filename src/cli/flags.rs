//! The command line: `rig`'s clap definitions, its help text, and the parsers of its values.

use std::path::{Path, PathBuf};

use clap::{Parser, Subcommand};
use rig_contract::msg::Role;
use rig_contract::scenario::RunMode;
use rig_processes::common::ProcessArgs;

/// Real-time hardware-in-the-loop style test rig for quadrotor flight controllers.
#[derive(Parser)]
#[command(version, about, long_about = None)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Option<Command>,
}

#[derive(Subcommand)]
pub(crate) enum Command {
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
#[command(mut_arg("out", |a| a.help(
    "Run folder (default: runs/<UTC time>-<scenario name>, a new one for every run); refused when it holds a run already, unless --force"
)))]
pub(crate) struct RunArgs {
    /// Scenario file (TOML). Default: the built-in default scenario (scenarios/default.toml).
    pub(super) scenario: Option<PathBuf>,
    /// `realtime` (wall clock) or `lockstep` (bit for bit `rig sim`); overrides the scenario's.
    #[arg(long, value_parser = parse_mode)]
    pub(super) mode: Option<RunMode>,
    /// Simulated duration, s; overrides the scenario's.
    #[arg(long)]
    pub(super) duration: Option<f64>,
    #[command(flatten)]
    pub(super) common: CommonArgs,
    /// Also write the JSON summary here.
    #[arg(long)]
    pub(super) json: Option<PathBuf>,
    /// Run id (default: a fresh one).
    #[arg(long)]
    pub(super) run_id: Option<String>,
    /// Start the processes from this folder's rig-plant, rig-attitude-ctl, ... instead of this
    /// executable's subcommands.
    #[arg(long)]
    pub(super) process_bin: Option<PathBuf>,
    #[command(flatten)]
    pub(super) verdicts: VerdictArgs,
    /// Leave this loop (`attitude` or `position`) to a process you start yourself with the run's
    /// id and scenario (docs/contract.md); repeatable.
    #[arg(long, value_parser = parse_external, value_name = "LOOP")]
    pub(super) external: Vec<Role>,
    /// Start the external loop's process yourself no more: the rig starts PROGRAM ARGS... (an
    /// argv, no shell) with `--run-id ID --scenario FILE` appended and RIG_RUN_ID / RIG_SCENARIO
    /// set, on the loop's core and priority, keeps its output in RUN_DIR/external-<loop>.log and
    /// supervises it. Must come last: everything after it is the command.
    #[arg(long, num_args = 1.., allow_hyphen_values = true, value_name = "PROGRAM ARGS")]
    pub(super) external_cmd: Vec<String>,
    /// How long to wait for an external process, s: to join, and in lockstep for each answer
    /// (default: the scenario's `[external] timeout_s`, 120).
    #[arg(long, value_name = "S")]
    pub(super) external_timeout: Option<f64>,
    /// Leave this loop (`attitude`) to another host, which joins with `rig join`: the run starts
    /// everything else plus a bridge on the scenario's `[remote] listen` endpoint and waits.
    #[arg(long, value_parser = parse_remote, value_name = "LOOP")]
    pub(super) remote: Option<Role>,
    /// Measure the machine's floor (as `rig baseline`) in a block before the flight and one
    /// after; the log and the summary get it and each loop's wake latency as a ratio to it.
    #[arg(long)]
    pub(super) baseline: bool,
    /// With --baseline: seconds per part of each block.
    #[arg(long, default_value_t = 3.0, requires = "baseline")]
    pub(super) baseline_seconds: f64,
    /// Serve the run live to Foxglove (its WebSocket protocol) on ADDR, 127.0.0.1:8765 if none
    /// is given (this machine only: pass 0.0.0.0:PORT to serve other machines); port 0 lets the
    /// kernel choose. The same topics as run.mcap; the server drops messages rather than slow
    /// the loops. Put it after the scenario (`rig run SCENARIO --live`) or write `--live=ADDR`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, value_parser = parse_live,
          default_missing_value = rig_processes::live_view::DEFAULT_ADDR)]
    pub(super) live: Option<std::net::SocketAddr>,
}

impl RunArgs {
    /// What `rig run` with no arguments means (the bare `rig`, the README's main command): clap's
    /// own defaults, never `Default`'s zeros (a zero `--external-timeout` is refused).
    pub(super) fn defaults() -> Self {
        #[derive(Parser)]
        struct Bare {
            #[command(flatten)]
            run: RunArgs,
        }
        Bare::parse_from(["rig"]).run
    }
}

#[derive(clap::Args)]
pub(crate) struct BaselineArgs {
    /// Scenario file (TOML) whose placement, periods and PM QoS setting to measure. Default: the
    /// built-in default scenario.
    pub(super) scenario: Option<PathBuf>,
    /// Seconds per part (each round of wake probes, of cyclictest, each round trip, the channel).
    #[arg(long, default_value_t = 5.0)]
    pub(super) seconds: f64,
    /// Also write the result as JSON here.
    #[arg(long)]
    pub(super) json: Option<PathBuf>,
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
#[command(mut_arg("out", |a| a.help(
    "Output folder (default: runs/<UTC time>-sweep-<name>, a new one for every sweep); refused when it holds a sweep or a run already, unless --force"
)))]
pub(crate) struct SweepArgs {
    #[command(subcommand)]
    pub(super) action: Option<SweepAction>,
    /// The sweep file (TOML): see `sweeps/` and docs/guide/sweeps.md (a file named `status`: `./status`).
    #[arg(required = true)]
    pub(super) sweep: Option<PathBuf>,
    #[command(flatten)]
    pub(super) common: CommonArgs,
    /// Runs in flight at once (default: the file's `jobs`, 0 = one per core; realtime: always 1).
    #[arg(long)]
    pub(super) jobs: Option<usize>,
    /// `sim`, `lockstep` or `realtime`; overrides the file's.
    #[arg(long, value_parser = parse_sweep_mode)]
    pub(super) mode: Option<rig_sweep::SweepMode>,
    /// Simulated duration of every run, s; overrides the file's.
    #[arg(long)]
    pub(super) duration: Option<f64>,
    /// Write every run's verdicts as JUnit XML here (a test suite per run).
    #[arg(long, value_name = "FILE.xml")]
    pub(super) junit: Option<PathBuf>,
    /// Fly only shard K of N (cells K, K+N, K+2N, ...) into DIR/shards/K-of-N/attempt-A/ (needs
    /// --out DIR, shared by all shards); `rig sweep-merge DIR` assembles the sweep.
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    pub(super) shard: Option<rig_sweep::shards::ShardSpec>,
    /// With --shard: rig runs (lockstep, realtime) write their folders under this folder
    /// (node-local storage), copied into the shard's runs/ at the end.
    #[arg(long, value_name = "DIR")]
    pub(super) scratch: Option<PathBuf>,
    /// Run the sweep as a Slurm job array, one task per shard, and a merge job after it (needs
    /// --out on storage every node sees; docs/slurm.md).
    #[arg(long, requires = "shards")]
    pub(super) slurm: bool,
    /// With --slurm: shards (array tasks).
    #[arg(long, value_name = "N")]
    pub(super) shards: Option<usize>,
    /// With --slurm: array tasks running at once (`%M`; default: all).
    #[arg(long, value_name = "M")]
    pub(super) max_parallel: Option<usize>,
    /// With --slurm: the partition (`#SBATCH --partition`).
    #[arg(long)]
    pub(super) partition: Option<String>,
    /// With --slurm: the account (`#SBATCH --account`).
    #[arg(long)]
    pub(super) account: Option<String>,
    /// With --slurm: each task's time limit, as sbatch takes it (`30`, `1:30:00`, `2-12`).
    #[arg(long, value_name = "LIMIT")]
    pub(super) time: Option<String>,
    /// With --slurm: CPUs per task (sim, lockstep; default: one per run in flight).
    #[arg(long, value_name = "C")]
    pub(super) cpus_per_task: Option<usize>,
    /// With --slurm: another `#SBATCH` line for both jobs (`--sbatch=--qos=long`); repeatable.
    #[arg(long = "sbatch", value_name = "LINE", allow_hyphen_values = true)]
    pub(super) sbatch: Vec<String>,
    /// With --slurm: write and print the batch scripts, submit nothing.
    #[arg(long, requires = "slurm")]
    pub(super) dry_run: bool,
}

#[derive(clap::Subcommand)]
pub(crate) enum SweepAction {
    /// Each shard of a sharded sweep done, running, pending, failed or missing, from its folder
    /// and (after --slurm) from squeue/scontrol.
    Status {
        /// The sweep folder (the shards' --out).
        dir: PathBuf,
    },
}

/// `--out`, `--force` and `--strict`, which `rig run`, `rig sim` and `rig sweep` take alike: where
/// the command writes, and whether a warning of `rig check` stops it. Each command's `mut_arg`
/// gives `--out` the help that says what its folder holds.
#[derive(clap::Args, Default, Clone)]
pub(crate) struct CommonArgs {
    /// The folder the command writes (each command says which).
    #[arg(short = 'o', long)]
    pub(super) out: Option<PathBuf>,
    /// With --out: write into the folder even if it holds a run already (its files are replaced).
    #[arg(long)]
    pub(super) force: bool,
    /// Refuse to run on a warning of `rig check` (a value that is legal but probably a mistake).
    #[arg(long)]
    pub(super) strict: bool,
}

/// `--golden` and `--junit`, shared by `rig run` and `rig sim`.
#[derive(clap::Args, Default, Clone)]
pub(crate) struct VerdictArgs {
    /// Compare with this golden summary.json within the scenario's `[golden]` tolerances.
    #[arg(long, value_name = "SUMMARY.json")]
    pub(super) golden: Option<PathBuf>,
    /// Write the verdicts as JUnit XML here.
    #[arg(long, value_name = "FILE.xml")]
    pub(super) junit: Option<PathBuf>,
}

#[derive(clap::Args, Default)]
#[command(mut_arg("out", |a| a.help(
    "Run folder for the summary (default: runs/<UTC time>-<scenario name>, a new one for every run); refused when it holds a run already, unless --force"
)))]
pub(crate) struct SimArgs {
    /// Scenario file (TOML). Default: the built-in default scenario (scenarios/default.toml).
    pub(super) scenario: Option<PathBuf>,
    #[command(flatten)]
    pub(super) common: CommonArgs,
    /// Write the JSON summary here instead of <run folder>/summary.json.
    #[arg(long)]
    pub(super) json: Option<PathBuf>,
    /// Do not write run.mcap (the summary only).
    #[arg(long)]
    pub(super) no_log: bool,
    /// Simulated duration, s; overrides the scenario's.
    #[arg(long)]
    pub(super) duration: Option<f64>,
    /// Timing replay: fly the schedule a recorded run had (when each command was computed and
    /// took effect), with that run's scenario, to reproduce its trajectory deterministically.
    #[arg(long, value_name = "RUN.mcap")]
    pub(super) schedule_from: Option<PathBuf>,
    #[command(flatten)]
    pub(super) verdicts: VerdictArgs,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bare_command_is_rig_run_with_its_documented_defaults() {
        // Regression (issue 12's session): `rig` alone refused its own default timeout.
        let a = RunArgs::defaults();
        assert_eq!(a.external_timeout, None);
        assert!(a.external_cmd.is_empty());
        assert!(a.scenario.is_none() && a.mode.is_none() && a.common.out.is_none() && !a.common.force && !a.baseline);
    }
}
