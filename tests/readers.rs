//! Logs of every mode read by the ecosystem's own tools, not by rig's code: Python's `mcap` with
//! `mcap-protobuf-support` decodes every message from its channel's FileDescriptorSet
//! (tests/readers/check_log.py), and `pymcap-cli doctor` checks the container with strict message
//! order. Both are installed by this test into a venv under `target/` (pinned versions; reused
//! when already there), so it runs, never skips, on a fresh clone with PyPI reachable.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

use serde_json::Value;

use crate::common::rig;

/// What the venv holds; a change here makes a new venv.
const REQUIREMENTS: &[&str] =
    &["mcap==1.6.0", "mcap-protobuf-support==0.6.0", "protobuf==7.37.0", "pymcap-cli==0.34.0"];

static VENV: Mutex<Option<PathBuf>> = Mutex::new(None);

/// The venv's `bin/`, made once per test run (and kept in `target/` for the next).
fn venv_bin() -> PathBuf {
    let mut made = VENV.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(p) = made.as_ref() {
        return p.clone();
    }
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("py-readers");
    let stamp = dir.join("requirements.txt");
    let wanted = REQUIREMENTS.join("\n");
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(wanted.as_str()) {
        let _ = std::fs::remove_dir_all(&dir);
        let ok = Command::new("python3").args(["-m", "venv"]).arg(&dir).status().expect("python3 runs");
        assert!(ok.success(), "cannot make a venv in {}", dir.display());
        let out = Command::new(dir.join("bin/pip"))
            .args(["install", "--quiet", "--disable-pip-version-check"])
            .args(REQUIREMENTS)
            .output()
            .expect("pip runs");
        assert!(out.status.success(), "pip install failed:\n{}", String::from_utf8_lossy(&out.stderr));
        std::fs::write(&stamp, &wanted).unwrap();
    }
    let bin = dir.join("bin");
    *made = Some(bin.clone());
    bin
}

/// What check_log.py says of `log`.
fn python_read(log: &Path) -> Value {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/readers/check_log.py");
    let out = Command::new(venv_bin().join("python")).arg(script).arg(log).output().expect("python runs");
    assert!(
        out.status.success(),
        "check_log.py failed on {}:\n{}",
        log.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("check_log.py prints JSON")
}

/// The findings `pymcap-cli doctor --strict-message-order` reports of `log` (any severity).
fn doctor(log: &Path) -> Vec<String> {
    let out = Command::new(venv_bin().join("pymcap-cli"))
        .args(["doctor", "--strict-message-order", "--format", "jsonl", "--file"])
        .arg(log)
        .output()
        .expect("pymcap-cli runs");
    let findings: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.contains("\"type\":\"finding\""))
        .map(str::to_string)
        .collect();
    assert!(
        out.status.success() || !findings.is_empty(),
        "doctor failed without findings:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    findings
}

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-readers-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Every check of one run's log; `realtime` runs have timing topics.
fn check_run(dir: &Path, realtime: bool) {
    let log = dir.join("run.mcap");
    let findings = doctor(&log);
    assert!(findings.is_empty(), "{}: doctor found:\n{}", log.display(), findings.join("\n"));
    let read = python_read(&log);
    let channels = read["channels"].as_object().expect("channels");
    for (topic, c) in channels {
        let n = c["messages"].as_u64().unwrap();
        assert!(n > 0, "{topic}");
        assert_eq!((c["encoding"].as_str(), c["schema_encoding"].as_str()), (Some("protobuf"), Some("protobuf")));
        for field in ["sequence_backwards", "log_time_backwards", "publish_not_log", "missing_fields"] {
            assert_eq!(c[field], 0, "{topic}: {field} in {}", log.display());
        }
        // Per-sample time: a data topic has as many distinct log times as messages (events
        // from several processes may share one: the run's start).
        if c["schema"].as_str().unwrap().starts_with("rig.") && topic != "/run/events" {
            assert_eq!(c["distinct_log_times"], n, "{topic}: log times not per sample in {}", log.display());
        }
    }
    for topic in ["/plant/state", "/attitude/rotor_command", "/tf", "/tf_static", "/pose", "/scene", "/log"] {
        assert!(channels.contains_key(topic), "{topic} missing from {}: {:?}", log.display(), channels.keys());
    }
    assert_eq!(channels["/scene"]["schema"], "foxglove.SceneUpdate");
    // The 3D view at a viewer's rate: at most 60 frames per second of flight.
    let states = channels["/plant/state"]["messages"].as_u64().unwrap();
    let frames = channels["/scene"]["messages"].as_u64().unwrap();
    assert!(frames * 1000 <= states * 60 + 1000 && frames * 1000 >= states * 20, "{frames} frames, {states} states");
    assert_eq!(channels.contains_key("/timing/plant"), realtime, "{:?}", channels.keys());
    // The run travels with its log: the summary (the launcher adds its wall time to the file
    // afterwards), the scenario as run, the layout written beside it.
    let attached = &read["attachments"];
    let text = |name: &str| attached[name]["text"].as_str().unwrap_or_else(|| panic!("no {name}: {attached}"));
    let without_wall = |t: &str| {
        let mut v: Value = serde_json::from_str(t).unwrap();
        v.as_object_mut().unwrap().remove("wall");
        v
    };
    let summary = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    assert_eq!(without_wall(text("summary.json")), without_wall(&summary));
    let scenario = rig_contract::scenario::Scenario::from_toml(text("scenario.toml"), "the attached scenario").unwrap();
    assert_eq!(scenario.duration_s, 3.0);
    let layout = std::fs::read_to_string(dir.join("layout.json")).unwrap();
    assert_eq!(text("layout.json"), layout);
    assert!(layout.contains("lichtblickPanelTitle") && layout.contains("foxglovePanelTitle"));
}

#[test]
fn a_sim_log_reads_with_python_readers_and_passes_the_doctor() {
    let dir = out_dir("sim");
    let out = rig(&["sim", "--duration", "3", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    check_run(&dir, false);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_lockstep_log_reads_with_python_readers_and_passes_the_doctor() {
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("lockstep");
    let out = rig(&["run", "--mode", "lockstep", "--duration", "3", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    check_run(&dir, false);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_realtime_log_reads_with_python_readers_and_passes_the_doctor() {
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("realtime");
    let out = rig(&["run", "--mode", "realtime", "--duration", "3", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    check_run(&dir, true);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A realtime log that `[log]` reduced (floats as `f32`, every topic at 200 Hz, decision 0026):
/// the same readers decode it from its schemas, to the values rig reads; each channel says what
/// was done to it; `rig report` gives the run's own summary (not one from the thinned samples);
/// timing replay refuses it, naming the topics.
#[test]
fn a_reduced_realtime_log_reads_with_python_readers_and_reports_the_runs_own_summary() {
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("reduced");
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("soak.toml");
    let default = include_str!("../scenarios/default.toml");
    std::fs::write(&scenario, format!("{default}\n[log]\nfloats = \"f32\"\nmax_rate_hz = 200\n")).unwrap();
    let run = dir.join("run");
    let out = rig(&["run", scenario.to_str().unwrap(), "--duration", "3", "--out", run.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let log = run.join("run.mcap");
    let findings = doctor(&log);
    assert!(findings.is_empty(), "doctor found:\n{}", findings.join("\n"));
    let read = python_read(&log);
    let channels = read["channels"].as_object().unwrap();
    let count = |t: &str| channels[t]["messages"].as_u64().unwrap();
    for (topic, c) in channels {
        for field in ["sequence_backwards", "log_time_backwards", "publish_not_log", "missing_fields"] {
            assert_eq!(c[field], 0, "{topic}: {field}");
        }
    }
    // 200 Hz of 3 s: about 600 (the loops run a few cycles past the plant's last step), against
    // 3,000 unthinned.
    for topic in ["/plant/state", "/attitude/internals", "/attitude/rotor_command", "/timing/attitude-ctl"] {
        assert!((595..=620).contains(&count(topic)), "{topic}: {}", count(topic));
    }
    assert!(count("/position/internals") >= 290, "a 100 Hz topic is under the cap: all of it");
    assert_eq!(count("/viewer/attitude_error"), count("/attitude/internals"));
    // Python decodes the floats to exactly what rig's decoder gives.
    let states = rig_recorder::read::read(&std::fs::read(&log).unwrap()).unwrap();
    let first: Vec<rig_contract::msg::PlantState> = states.decode(&rig_contract::topic::PLANT_STATE).unwrap();
    let python: Vec<f64> = read["first_position_m"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(python, first[0].position_m.to_vec());
    assert!(first.iter().all(|s| s.position_m.iter().all(|x| f64::from(*x as f32) == *x)), "f32 values");
    // The run's summary, computed from every message, is what `rig report` says.
    let json = dir.join("report.json");
    let out = rig(&["report", log.to_str().unwrap(), "--json", json.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let strip = |t: &str| {
        let mut v: Value = serde_json::from_str(t).unwrap();
        v.as_object_mut().unwrap().remove("wall");
        v
    };
    let summary = strip(&std::fs::read_to_string(run.join("summary.json")).unwrap());
    assert_eq!(strip(&std::fs::read_to_string(&json).unwrap()), summary);
    let cycles = summary["timing"]["processes"]["attitude-ctl"]["cycles"].as_u64();
    assert!(cycles.is_some_and(|c| c >= 2_900), "the summary counts every cycle, not the log's: {cycles:?}");
    let out = rig(&["sim", "--schedule-from", log.to_str().unwrap(), "--out", dir.join("replay").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("thins plant/state") && err.contains("a timing replay needs every one"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
