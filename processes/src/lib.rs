//! The rig's processes. Each role wires one node of `rig_sim::nodes` (the same logic `rig sim`
//! runs) to the bus and a clock; the launcher starts, supervises and stops them.
//!
//! - [`plant`], [`controller`] (attitude and position), [`recorder`]: the roles' shells;
//! - [`common`]: what every shell shares (joining a run, Ready, stop, events, timing and stats);
//! - [`inject`]: the scenario's timing faults (`[noise.<loop>]`) applied by a realtime loop;
//! - [`launcher`]: `rig run` (placement, start order, supervision, the summary);
//! - [`external_log`]: an external loop's output, kept in the run folder up to a size;
//! - [`noise`]: the CPU burners a scenario's `[noise.cpu]` starts beside the loops (a process of
//!   the run, started and stopped by the launcher);
//! - [`bridge`]: `rig bridge` and `rig join`, the two ends of a run with a remote role;
//! - [`live_view`]: the recorder's Foxglove WebSocket server;
//! - [`run_dir`]: run folders (one per run, never shared, locked while a command writes them).
//!
//! Offline analysis of logs is `rig-analysis`; measuring the machine is `rig-machine`.
//!
//! Every process is started by `rig <role> --run-id ID --scenario FILE` or by its standalone
//! binary (`rig-plant`, `rig-attitude-ctl`, `rig-position-ctl`, `rig-recorder`).

pub mod bridge;
pub mod common;
pub mod controller;
pub mod external_log;
pub mod inject;
pub mod launcher;
pub mod live_view;
pub mod noise;
pub mod plant;
pub mod recorder;
pub mod run_dir;

use std::process::ExitCode;

use rig_contract::msg::Role;

/// Runs one role's process with already-parsed arguments.
pub fn run_role(role: Role, args: common::ProcessArgs, out: Option<std::path::PathBuf>) -> anyhow::Result<()> {
    match role {
        Role::Plant => plant::main(args),
        Role::Attitude => controller::attitude_main(args),
        Role::Position => controller::position_main(args),
        Role::Recorder => {
            recorder::main(recorder::RecorderArgs { process: args, out: out.unwrap_or_else(|| ".".into()), live: None })
        }
        Role::Launcher => anyhow::bail!("the launcher is `rig run`"),
        Role::Bridge => anyhow::bail!("the bridge is `rig bridge`"),
    }
}

#[derive(clap::Parser)]
struct StandaloneArgs {
    #[command(flatten)]
    process: common::ProcessArgs,
    /// Recorder only: the run folder.
    #[arg(long)]
    out: Option<std::path::PathBuf>,
}

/// `main` of a standalone process binary.
pub fn standalone_main(role: Role) -> ExitCode {
    use clap::Parser;
    let args = StandaloneArgs::parse();
    match run_role(role, args.process, args.out) {
        // Cut short by a signal: the status a shell gives a process that signal ended.
        Ok(()) => common::ended_by_signal().map_or(ExitCode::SUCCESS, |sig| ExitCode::from(128 + sig as u8)),
        Err(e) => {
            eprintln!("rig-{}: {e:#}", role.name());
            ExitCode::from(2)
        }
    }
}
