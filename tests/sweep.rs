//! `rig sweep`: a small matrix end to end, its table, and its errors.

use std::path::{Path, PathBuf};

use crate::common::{fresh_dir, rig, scenario_path};
use crate::rig::ONE_RIG_AT_A_TIME;

fn dir(tag: &str) -> std::path::PathBuf {
    fresh_dir(&format!("sweep-{tag}"))
}

/// 2 controllers x 2 noise levels x 2 uncertainty cases x 2 seeds, 1 s each.
pub fn small_sweep(d: &Path, extra: &str) -> PathBuf {
    let base = scenario_path("default");
    let pid = scenario_path("pid-table-7.3-worst");
    let src = format!(
        r#"name = "small"
base = "{}"
duration_s = 1.0
seeds = 2
{extra}
[uncertainty]
corners = ["base", "light"]
[[axis]]
name = "controller"
[[axis.values]]
name = "PID"
from = "{}"
take = ["attitude", "position"]
[[axis.values]]
name = "CSMC"
[[axis]]
name = "noise"
[[axis.values]]
name = "none"
[[axis.values]]
name = "slow"
level = 2.5
[axis.values.set."noise.attitude".compute_delay]
delay = {{ exponential = {{ mean_us = 1500 }} }}
"#,
        base.display(),
        pid.display()
    );
    let p = d.join("small.toml");
    std::fs::write(&p, src).unwrap();
    p
}

pub fn csv_rows(p: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    text.lines().map(|l| l.split(',').map(String::from).collect()).collect()
}

#[test]
fn a_small_sweep_runs_end_to_end_and_its_table_has_every_cell() {
    let d = dir("sim");
    let file = small_sweep(&d, "");
    let out = d.join("out");
    let o = rig(&["sweep", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    let runs = csv_rows(&out.join("runs.csv"));
    let head = &runs[0];
    assert_eq!(runs.len(), 1 + 16, "one row per run");
    let col = |name: &str| head.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name}"));
    // Every combination of every axis, uncertainty case and seed, exactly once.
    let mut seen: Vec<String> = runs[1..]
        .iter()
        .map(|r| format!("{} {} {} {}", r[col("controller")], r[col("noise")], r[col("uncertainty")], r[col("seed")]))
        .collect();
    seen.sort();
    seen.dedup();
    assert_eq!(seen.len(), 16);
    for r in &runs[1..] {
        assert_eq!(r[col("status")], "ok", "{r:?}");
        let rms: f64 = r[col("rms_error")].parse().unwrap();
        assert!(rms.is_finite() && rms > 0.0);
        // 1.5 ms of compute on every 1 ms cycle: every slow cycle is late; none without noise.
        let misses: u64 = r[col("deadline_misses")].parse().unwrap();
        assert_eq!(misses > 0, r[col("noise")] == "slow", "{r:?}");
        assert_eq!(r[col("noise_level")], if r[col("noise")] == "slow" { "2.5" } else { "0" });
    }
    // The two corners are two plants: the same controller tracks them differently.
    let rms_of = |corner: &str| {
        runs[1..].iter().find(|r| r[col("uncertainty")] == corner && r[col("controller")] == "CSMC").unwrap()
            [col("rms_error")]
        .clone()
    };
    assert_ne!(rms_of("base"), rms_of("light"));
    let table = csv_rows(&out.join("table.csv"));
    assert_eq!(table.len(), 1 + 4, "one row per controller x noise");
    assert!(table[1..].iter().all(|r| r[2] == "4"), "4 runs per row: {table:?}");
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    for c in ["| PID | none |", "| PID | slow |", "| CSMC | none |", "| CSMC | slow |", "first diverges"] {
        assert!(md.contains(c), "missing `{c}`:\n{md}");
    }
    assert!(std::fs::metadata(out.join("sweep.png")).unwrap().len() > 10_000);
    // Each run's scenario is kept, and flies alone to the same figures. The sweep's 1 s cut off
    // the default's step at 1 s: as written that is an error, and `--duration` says it is meant.
    let cell = out.join("cells").join("0003.toml");
    let o = rig(&["sim", cell.to_str().unwrap(), "--no-log", "--out", d.join("again").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("reference.step.at_s: 1 s is not inside the run"));
    let again_dir = d.join("again");
    let o = rig(&["sim", cell.to_str().unwrap(), "--duration", "1", "--no-log", "--out", again_dir.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let again =
        rig_metrics::Summary::from_json(&std::fs::read_to_string(d.join("again").join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(again.axes["x"].rms_error.to_string(), runs[4][col("rms_error")]);
}

#[test]
fn a_lockstep_sweep_measures_what_the_sim_sweep_does() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let d = dir("lockstep");
    let file = small_sweep(&d, "");
    let (sim, lock) = (d.join("sim"), d.join("lockstep"));
    let o = rig(&["sweep", file.to_str().unwrap(), "--out", sim.to_str().unwrap(), "--duration", "0.5"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = rig(&[
        "sweep",
        file.to_str().unwrap(),
        "--mode",
        "lockstep",
        "--out",
        lock.to_str().unwrap(),
        "--duration",
        "0.5",
    ]);
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    let (a, b) = (csv_rows(&sim.join("runs.csv")), csv_rows(&lock.join("runs.csv")));
    let wall = a[0].iter().position(|h| h == "wall_s").unwrap();
    let strip = |rows: Vec<Vec<String>>| -> Vec<Vec<String>> {
        rows.into_iter()
            .map(|mut r| {
                r.remove(wall);
                r
            })
            .collect()
    };
    assert_eq!(strip(a), strip(b), "lockstep flies the sim's schedule: every figure equal");
    assert!(lock.join("runs").join("0000").join("run.mcap").exists());
}

#[test]
fn bad_sweep_files_name_the_file_the_line_and_the_cell() {
    let d = dir("errors");
    // An unknown field: the file and its line.
    let file = small_sweep(&d, "bogus = 1");
    let o = rig(&["sweep", file.to_str().unwrap(), "--out", d.join("o").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("small.toml:5") && err.contains("bogus"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // A value that makes a cell's scenario invalid: the cell and the field.
    let src =
        std::fs::read_to_string(&file).unwrap().replace("bogus = 1", "").replace("mean_us = 1500", "mean_us = -3");
    std::fs::write(&file, src).unwrap();
    let o = rig(&["sweep", file.to_str().unwrap(), "--out", d.join("o").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("noise=slow") && err.contains("noise.attitude.compute_delay.delay.exponential.mean_us"),
        "{err}"
    );
    // A plot axis that does not exist.
    let src = std::fs::read_to_string(&file).unwrap().replace("mean_us = -3", "mean_us = 3") + "[plot]\nx = \"nope\"\n";
    std::fs::write(&file, src).unwrap();
    let o = rig(&["sweep", file.to_str().unwrap(), "--out", d.join("o").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("plot.x") && err.contains("nope"), "{err}");
}

#[test]
fn the_shipped_sweeps_expand() {
    for name in ["thesis-under-noise", "eps-vs-period-and-delay", "monte-carlo-pid-vs-csmc"] {
        let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("sweeps").join(format!("{name}.toml"));
        let f = rig_sweep::SweepFile::load(&file).unwrap_or_else(|e| panic!("{e}"));
        let cells = rig_sweep::matrix::expand(&f, &file).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        let per: usize = f.axis.iter().map(|a| a.values.len()).product();
        assert_eq!(cells.len(), per * rig_sweep::matrix::cases(&f).len() * f.seeds.list().len(), "{name}");
        // A merge knows every cell's place from the sweep alone, and keeps the sweep as TOML.
        let places: Vec<rig_sweep::matrix::Place> = cells.iter().map(|c| c.place()).collect();
        assert_eq!(places, rig_sweep::matrix::places(&f), "{name}");
        // (It checks that the TOML reads back as the same sweep.)
        rig_sweep::shards::sweep_toml(&f).unwrap_or_else(|e| panic!("{name}: {e:#}"));
    }
}
