//! `super-twisting-rig`: the whole `rig` command with the super-twisting law registered. Every
//! subcommand works (`run`, `sim`, `sweep`, ...), and `rig run` starts its processes from this
//! binary, so the law flies in the attitude process too.

fn main() -> std::process::ExitCode {
    super_twisting::register();
    rig_cli::main()
}
