//! The references under `docs/reference/`, generated from the code they describe (the clap
//! definitions, the scenario schema, the message catalogue), and the tests that fail when a
//! committed file differs from what the code says now. `RIG_WRITE_DOCS=1` rewrites them:
//! `RIG_WRITE_DOCS=1 cargo test -p rig --lib reference` (decision 0040).

mod cli;
mod messages;
mod rust;
mod scenario;
mod summary;

/// The command that rewrites every generated reference.
const REWRITE: &str = "RIG_WRITE_DOCS=1 cargo test -p rig --lib reference";

/// Compares `docs/reference/{file}` with `generated`, or rewrites it under `RIG_WRITE_DOCS`.
fn check(file: &str, generated: &str) {
    let path = rust::root().join("docs/reference").join(file);
    if std::env::var_os("RIG_WRITE_DOCS").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, generated).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    if committed != generated {
        let line = committed
            .lines()
            .zip(generated.lines())
            .position(|(a, b)| a != b)
            .map_or(committed.lines().count().min(generated.lines().count()) + 1, |n| n + 1);
        panic!(
            "docs/reference/{file} differs from what the code says now (first at line {line}): rewrite it with `{REWRITE}`"
        );
    }
}

#[test]
fn scenario_reference_is_the_schema() {
    let (text, _) = scenario::generate();
    check("scenario.md", &text);
}

#[test]
fn cli_reference_is_the_command_line() {
    check("cli.md", &cli::generate());
}

#[test]
fn messages_reference_is_the_catalogue() {
    check("messages.md", &messages::generate());
}
