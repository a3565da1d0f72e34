//! The CPU noise process (see `rig_processes::noise`).

fn main() -> std::process::ExitCode {
    rig_processes::noise::standalone_main()
}
