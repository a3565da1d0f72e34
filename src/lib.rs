//! `rig`: the command users run. A thin shell over the libraries: parse, load, run, report.
//!
//! [`cli::flags`] is the command line, [`cli`] sends each command to its module, and [`exit`]
//! decides every exit status.

use std::process::ExitCode;

use clap::Parser;

mod cli;
mod exit;
#[cfg(test)]
mod reference;

use exit::Exit;

/// `rig`'s `main`: parses the command line and runs it. A crate that brings its own laws
/// registers them ([`attitude_ctl::plugin::register`]) and then calls this from its own `main`, so
/// that its binary is a whole rig (the launcher starts each process from the running executable).
pub fn main() -> ExitCode {
    // clap's own exit (`Error::exit`) prints the same and exits 2 for a usage error, 0 for
    // `--help` and `--version`; here those statuses are `Exit`'s like every other.
    let cli = match cli::flags::Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { Exit::Error } else { Exit::Success }.into();
        }
    };
    match cli::run(cli) {
        Ok(exit) => exit.into(),
        Err(e) => {
            eprintln!("rig: {e:#}");
            Exit::Error.into()
        }
    }
}
