//! Bad scenarios give an error that names the file, the line and the field; never a panic.

use rig_contract::scenario::Scenario;

const GOOD: &str = include_str!("../scenarios/default.toml");

fn err(src: &str) -> String {
    Scenario::from_toml(src, "bad.toml").expect_err("should be rejected").to_string()
}

fn line_of(src: &str, needle: &str) -> usize {
    src.lines().position(|l| l.contains(needle)).expect("needle") + 1
}

#[test]
fn the_default_scenario_is_valid() {
    Scenario::from_toml(GOOD, "default.toml").unwrap();
}

#[test]
fn unknown_field_names_its_line() {
    let src = GOOD.replace("mass_kg = 1.5\n", "mass_kg = 1.5\nmas_kg = 1.5\n");
    let e = err(&src);
    assert!(e.starts_with(&format!("bad.toml:{}:", line_of(&src, "mas_kg"))), "{e}");
    assert!(e.contains("unknown field `mas_kg`"), "{e}");
}

#[test]
fn wrong_type_names_its_line() {
    let src = GOOD.replace("arm_m = 0.2\n", "arm_m = \"0.2\"\n");
    let e = err(&src);
    assert!(e.starts_with(&format!("bad.toml:{}:", line_of(&src, "arm_m = \"0.2\""))), "{e}");
}

#[test]
fn negative_mass_names_field_and_line() {
    let src = GOOD.replace("mass_kg = 1.5", "mass_kg = -1.5");
    let e = err(&src);
    assert_eq!(
        e,
        format!("bad.toml:{}: plant.quadrotor.mass_kg: must be > 0 (got -1.5)", line_of(&src, "mass_kg = -1.5"))
    );
}

#[test]
fn eps_must_be_positive() {
    let src = GOOD.replace(
        "pitch = { a = 6.0, k1 = 10.0, k2 = 2.4, eps = 0.1 }",
        "pitch = { a = 6.0, k1 = 10.0, k2 = 2.4, eps = 0.0 }",
    );
    let e = err(&src);
    assert!(e.contains(&format!(":{}: attitude.law.ch7.pitch.eps: must be > 0", line_of(&src, "eps = 0.0"))), "{e}");
}

#[test]
fn rate_must_be_a_whole_number_of_plant_periods() {
    let src = GOOD.replace("rate_hz = 100\n", "rate_hz = 400\n");
    let e = err(&src);
    assert!(e.contains("position.rate_hz") && e.contains("whole number of plant periods"), "{e}");
    let src = GOOD.replace("step_ns = 100_000", "step_ns = 300_000");
    let e = err(&src);
    assert!(e.contains("rate_hz") && e.contains("whole number of plant steps"), "{e}");
}

#[test]
fn a_missing_axis_is_named() {
    let src = GOOD.replace("yaw = { a = 6.0, k1 = 1.0, k2 = 0.54, eps = 0.1 }\n", "");
    let e = err(&src);
    assert!(e.contains("attitude.law.ch7") && e.contains("`yaw`"), "{e}");
}

#[test]
fn every_problem_is_listed() {
    let src = GOOD.replace("mass_kg = 1.5", "mass_kg = -1.5").replace("arm_m = 0.2", "arm_m = 0.0");
    let e = err(&src);
    assert!(e.contains("mass_kg") && e.contains("also plant.quadrotor.arm_m"), "{e}");
}

#[test]
fn the_binary_reports_without_a_panic() {
    let dir = std::env::temp_dir().join(format!("rig-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, GOOD.replace("duration_s = 10.0", "duration_s = -1.0")).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rig"))
        .arg("sim")
        .arg(&path)
        .arg("--out")
        .arg(dir.join("run"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.starts_with("rig: ") && stderr.contains("bad.toml:") && stderr.contains("duration_s"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let missing =
        std::process::Command::new(env!("CARGO_BIN_EXE_rig")).args(["sim", "/nonexistent/x.toml"]).output().unwrap();
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("cannot read the scenario"));
    let _ = std::fs::remove_dir_all(&dir);
}
