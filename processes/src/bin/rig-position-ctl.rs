//! The position-ctl process (see `rig_processes`).

fn main() -> std::process::ExitCode {
    rig_processes::standalone_main(rig_contract::msg::Role::Position)
}
