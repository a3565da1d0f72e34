//! The `rig` command; everything is in the `rig_cli` library (`src/lib.rs`), so a crate with its
//! own laws can build the same command with them registered.

fn main() -> std::process::ExitCode {
    rig_cli::main()
}
