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
    let (text, undocumented) = scenario::generate();
    check("scenario.md", &text);
    // Every field's meaning is its doc comment: a field without one has an empty row.
    assert!(
        undocumented.is_empty(),
        "scenario fields without a doc comment (write one at the field in contract/src/scenario/, then `{REWRITE}`):\n{}",
        undocumented.join("\n")
    );
}

#[test]
fn cli_reference_is_the_command_line() {
    check("cli.md", &cli::generate());
}

#[test]
fn messages_reference_is_the_catalogue() {
    let text = messages::generate();
    check("messages.md", &text);
    // docs/contract.md carries the layouts and constants a loop uses, between markers.
    check_region("../contract.md", "messages", &messages::for_a_loop(&text));
}

/// Compares the part of `docs/reference/{file}` between `<!-- generated: {name} -->` and
/// `<!-- end: {name} -->` with `generated`, or rewrites that part under `RIG_WRITE_DOCS`.
fn check_region(file: &str, name: &str, generated: &str) {
    let path = rust::root().join("docs/reference").join(file);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let (open, close) = (format!("<!-- generated: {name} -->\n"), format!("<!-- end: {name} -->"));
    let (Some(a), Some(b)) = (text.find(&open), text.find(&close)) else {
        panic!("{file}: no `{open}` ... `{close}` markers around the generated {name}");
    };
    let committed = &text[a + open.len()..b];
    if std::env::var_os("RIG_WRITE_DOCS").is_some() {
        let new = format!("{}{open}{generated}{}", &text[..a], &text[b..]);
        std::fs::write(&path, new).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
        return;
    }
    assert!(
        committed == generated,
        "docs/{}: the generated {name} between its markers differs from the code: rewrite it with `{REWRITE}`",
        file.trim_start_matches("../")
    );
}

#[test]
fn the_crate_map_lists_every_workspace_member() {
    let manifest = std::fs::read_to_string(rust::root().join("Cargo.toml")).unwrap();
    let list = manifest.split("members = [").nth(1).and_then(|r| r.split(']').next()).expect("workspace.members");
    let members: Vec<&str> = list.split('"').skip(1).step_by(2).collect();
    assert!(members.len() > 10, "workspace.members: {members:?}");
    let map = std::fs::read_to_string(rust::root().join("docs/architecture.md")).unwrap();
    let missing: Vec<&&str> = members.iter().filter(|m| !map.contains(&format!("`{m}/`"))).collect();
    assert!(missing.is_empty(), "docs/architecture.md's crate map lacks the workspace members {missing:?}");
}
