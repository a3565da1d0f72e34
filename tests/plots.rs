//! The plots a run draws from its messages as it ends (`rig sim` in its own process, `rig run` in
//! the recorder) are the very plots `rig report` draws from the log afterwards, byte for byte.

use std::collections::BTreeMap;
use std::path::Path;

use crate::common::{fresh_dir, rig};

/// The files of the `plots:` line of a command's output.
fn listed(stdout: &[u8]) -> Vec<String> {
    let text = String::from_utf8_lossy(stdout);
    let line = text.lines().find_map(|l| l.strip_prefix("plots: ")).unwrap_or_else(|| panic!("no plots line:\n{text}"));
    line.split(", ").map(str::to_string).collect()
}

/// Each listed plot's bytes.
fn read_plots(dir: &Path, names: &[String]) -> BTreeMap<String, Vec<u8>> {
    names
        .iter()
        .map(|n| {
            let bytes = std::fs::read(dir.join(n)).unwrap_or_else(|e| panic!("{n}: {e}"));
            assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000, "{n}: {} bytes", bytes.len());
            (n.clone(), bytes)
        })
        .collect()
}

/// `rig report` on the run's log lists the same plots and redraws them identically (into its
/// `report/` folder: never over the run's own).
fn report_redraws_the_same(dir: &Path, drawn: &BTreeMap<String, Vec<u8>>, names: &[String]) {
    let rep = rig(&["report", dir.join("run.mcap").to_str().unwrap()]);
    assert!(rep.status.success(), "{}", String::from_utf8_lossy(&rep.stderr));
    assert_eq!(listed(&rep.stdout), names);
    for (n, bytes) in read_plots(&dir.join("report"), names) {
        assert!(bytes == drawn[&n], "{n}: the run's plot and the report's differ");
    }
}

#[test]
fn a_sims_plots_are_the_reports_plots_of_its_log() {
    let dir = fresh_dir("plots-sim");
    let out = rig(&["sim", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let names = listed(&out.stdout);
    for n in ["position.png", "attitude.png", "rotors.png", "phase_pitch.png", "spectrum.png"] {
        assert!(names.iter().any(|m| m == n), "{n} not in {names:?}");
    }
    let drawn = read_plots(&dir, &names);
    report_redraws_the_same(&dir, &drawn, &names);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_lockstep_runs_plots_come_from_its_recorder_and_equal_the_reports() {
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir("plots-lockstep");
    // An earlier run's plot this run does not draw (no [sensors]): removed with that run
    // (--force), not listed.
    std::fs::write(dir.join("summary.json"), b"{}").unwrap();
    std::fs::write(dir.join("estimation_position.png"), b"stale").unwrap();
    let out = rig(&["run", "--mode", "lockstep", "--duration", "2", "--out", dir.to_str().unwrap(), "--force"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let names = listed(&out.stdout);
    for n in ["position.png", "attitude.png", "rotors.png", "phase_pitch.png", "spectrum.png"] {
        assert!(names.iter().any(|m| m == n), "{n} not in {names:?}");
    }
    // Lockstep logs no loop timing: no timing plots.
    assert!(!names.iter().any(|m| m == "wake_latency.png"), "{names:?}");
    assert!(!dir.join("estimation_position.png").exists(), "an earlier run's plot stayed");
    let drawn = read_plots(&dir, &names);
    report_redraws_the_same(&dir, &drawn, &names);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_single_axis_runs_plots_draw_its_axis_only_and_equal_the_reports() {
    let dir = fresh_dir("plots-single-axis");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-sat-eps-0.1.toml");
    let out = rig(&["sim", scenario, "--duration", "1", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let names = listed(&out.stdout);
    // A pitch-only plant has no position to plot; its attitude plot is one panel and the error.
    assert_eq!(names, ["attitude.png", "phase_pitch.png", "spectrum.png"]);
    let drawn = read_plots(&dir, &names);
    let height = |png: &[u8]| u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert!(height(&drawn["attitude.png"]) < 600, "attitude.png: {} px high", height(&drawn["attitude.png"]));
    report_redraws_the_same(&dir, &drawn, &names);
    let _ = std::fs::remove_dir_all(&dir);
}
