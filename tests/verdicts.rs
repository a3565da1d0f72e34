//! Verdicts: `[[verdicts]]` and `--golden` evaluated by `rig sim`, `rig run` and `rig sweep`,
//! failing when they should, with JUnit XML.

use std::path::{Path, PathBuf};

use crate::common::{fresh_dir, rig, scenario_path};
use crate::rig::ONE_RIG_AT_A_TIME;

fn dir(tag: &str) -> std::path::PathBuf {
    fresh_dir(&format!("verdicts-{tag}"))
}

fn scenario(d: &Path, extra: &str) -> PathBuf {
    let src =
        std::fs::read_to_string(scenario_path("default")).unwrap().replace("duration_s = 10.0", "duration_s = 6.0");
    let p = d.join("verdicts.toml");
    std::fs::write(&p, format!("{src}\n{extra}")).unwrap();
    p
}

const VERDICTS: &str = r#"
[[verdicts]]
name = "no divergence"
metric = "diverged"
max = 0

[[verdicts]]
name = "x within 10 cm at the end"
metric = "axes.x.steady_state_error"
abs_max = 0.1

[[verdicts]]
name = "x within 1 mm at the end"
metric = "axes.x.steady_state_error"
abs_max = 0.001

[[verdicts]]
metric = "timing.processes.attitude-ctl.deadline_miss_share"
max = 0.5
"#;

#[test]
fn rig_sim_prints_each_verdict_fails_when_one_fails_and_writes_junit() {
    let d = dir("sim");
    let s = scenario(&d, VERDICTS);
    let junit = d.join("verdicts.xml");
    let o = rig(&[
        "sim",
        s.to_str().unwrap(),
        "--no-log",
        "--out",
        d.join("o").to_str().unwrap(),
        "--junit",
        junit.to_str().unwrap(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(4), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("verdicts: 2 of 4 passed"), "{out}");
    assert!(out.contains("PASS  no divergence"), "{out}");
    assert!(out.contains("PASS  x within 10 cm at the end"), "{out}");
    // The failing one says what was measured (the CSMC's offset in the worst corner is ~4 cm).
    let line = out.lines().find(|l| l.contains("x within 1 mm")).unwrap();
    assert!(line.trim_start().starts_with("FAIL") && line.contains("axes.x.steady_state_error = -0.0"), "{line}");
    // A timing figure does not exist in a sim run: skipped, not failed.
    assert!(out.contains("SKIP  timing.processes.attitude-ctl.deadline_miss_share <= 0.5"), "{out}");
    let xml = std::fs::read_to_string(&junit).unwrap();
    assert!(xml.contains("tests=\"4\"") && xml.contains("failures=\"1\"") && xml.contains("<failure"), "{xml}");
    // Without the failing verdict, the same run passes.
    let passing = VERDICTS.replace("abs_max = 0.001", "abs_max = 0.1");
    let s = scenario(&d, &passing);
    let o = rig(&["sim", s.to_str().unwrap(), "--no-log", "--out", d.join("o2").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stdout));
}

#[test]
fn a_run_is_compared_with_a_golden_summary_within_tolerances() {
    let d = dir("golden");
    let tol = "[golden]\ntolerance = { \"axes.x.rms_error\" = 1e-9, \"saturation.share\" = 1e-9 }\n";
    let s = scenario(&d, tol);
    let o = rig(&["sim", s.to_str().unwrap(), "--no-log", "--out", d.join("golden").to_str().unwrap()]);
    assert!(o.status.success());
    let golden = d.join("golden").join("summary.json");
    // The same scenario again: equal within any tolerance (the simulation is deterministic).
    let o = rig(&[
        "sim",
        s.to_str().unwrap(),
        "--no-log",
        "--out",
        d.join("again").to_str().unwrap(),
        "--golden",
        golden.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stdout));
    assert!(String::from_utf8_lossy(&o.stdout).contains("PASS  golden: axes.x.rms_error"));
    // A changed gain moves the figures past the tolerance: the comparison fails, saying by how much.
    let changed = std::fs::read_to_string(&s).unwrap().replace("k3 = 0.6, k4 = 2.25 }\ny", "k3 = 0.9, k4 = 2.25 }\ny");
    std::fs::write(&s, changed).unwrap();
    let o = rig(&[
        "sim",
        s.to_str().unwrap(),
        "--no-log",
        "--out",
        d.join("changed").to_str().unwrap(),
        "--golden",
        golden.to_str().unwrap(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(4), "{out}");
    assert!(out.contains("FAIL  golden: axes.x.rms_error") && out.contains("against golden"), "{out}");
}

#[test]
fn rig_run_evaluates_timing_verdicts_and_a_sweep_counts_failed_runs() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let d = dir("run");
    // A timing verdict that holds on any machine and one that cannot.
    let v = "[[verdicts]]\nmetric = \"timing.processes.attitude-ctl.deadline_miss_share\"\nmax = 1.0\n\
             [[verdicts]]\nmetric = \"timing.processes.attitude-ctl.cycles\"\nmin = 1e9\n";
    let s = scenario(&d, v);
    let o = rig(&["run", s.to_str().unwrap(), "--duration", "1", "--out", d.join("rt").to_str().unwrap()]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(4), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("PASS  timing.processes.attitude-ctl.deadline_miss_share <= 1"), "{out}");
    assert!(out.contains("FAIL  timing.processes.attitude-ctl.cycles >= 1000000000"), "{out}");

    // A sweep: the verdict fails in the run with a slow attitude loop only (sim figures are exact:
    // 41.23 % saturated without the delay, 41.43 % with it).
    let sweep = format!(
        r#"name = "v"
base = "{}"
duration_s = 3.0
[[axis]]
name = "noise"
[[axis.values]]
name = "none"
[[axis.values]]
name = "slow"
[axis.values.set."noise.attitude".compute_delay]
delay = {{ fixed = {{ us = 300 }} }}
"#,
        scenario(&d, "[[verdicts]]\nname = \"saturation\"\nmetric = \"saturation.share\"\nmax = 0.4133\n").display()
    );
    let file = d.join("v.toml");
    std::fs::write(&file, sweep).unwrap();
    let junit = d.join("sweep.xml");
    let o = rig(&[
        "sweep",
        file.to_str().unwrap(),
        "--out",
        d.join("sw").to_str().unwrap(),
        "--junit",
        junit.to_str().unwrap(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    let runs = std::fs::read_to_string(d.join("sw").join("runs.csv")).unwrap();
    assert_eq!(o.status.code(), Some(4), "{out}\n{runs}");
    assert!(out.contains("verdicts: 1 of 2 runs failed one"), "{out}\n{runs}");
    assert!(
        runs.lines().nth(2).unwrap().contains("saturation") && !runs.lines().nth(1).unwrap().contains("saturation"),
        "{runs}"
    );
    let xml = std::fs::read_to_string(&junit).unwrap();
    assert!(xml.contains("noise=slow") && xml.contains("failures=\"1\""), "{xml}");
}
