//! The recorder process (see `rig_processes`).

fn main() -> std::process::ExitCode {
    rig_processes::recorder::standalone_main()
}
