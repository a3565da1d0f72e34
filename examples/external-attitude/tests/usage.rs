//! The example's own checks (flying a run is tested by the rig's `tests/rig.rs`, which starts this
//! binary against a launcher; having a test here also makes `cargo test --workspace` build it).

use std::process::Command;

#[test]
fn without_its_arguments_it_says_how_to_start_it() {
    let out = Command::new(env!("CARGO_BIN_EXE_external-attitude")).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("usage: external-attitude --run-id ID --scenario FILE"), "{err}");
}

#[test]
fn a_scenario_that_cannot_be_read_is_named() {
    let out = Command::new(env!("CARGO_BIN_EXE_external-attitude"))
        .args(["--run-id", "nope", "--scenario", "/nonexistent/scenario.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/scenario.toml") && err.contains("cannot read"), "{err}");
}
