//! The log: every message to MCAP, readable by Foxglove's rules, summarised again by `rig report`,
//! recoverable after a crash, and refused with a clear error when it cannot be written.

use std::path::{Path, PathBuf};
use std::process::Command;

use rig_recorder::encode;
use rig_recorder::read::read;

use crate::common::rig;

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-log-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn without_wall(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("wall");
    v
}

#[test]
fn sim_log_matches_its_schemas_and_the_report_equals_the_live_summary() {
    let dir = out_dir("sim");
    let out = rig(&["sim", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(dir.join("run.mcap")).unwrap();
    let log = read(&bytes).unwrap();
    assert_eq!(log.outcome.state, rig_recorder::read::LogState::Finished, "{}", log.outcome.describe());
    // Every channel is protobuf with its FileDescriptorSet, and every rig message decodes
    // (tests/readers.rs reads them again with Python's own mcap and protobuf readers).
    let mut decoded = 0;
    struct Nothing;
    impl rig_contract::catalogue::EveryMessage for Nothing {
        fn message<T: rig_contract::catalogue::Message>(&mut self, _: &rig_contract::catalogue::Topic<T>, _: &T) {}
    }
    for c in &log.channels {
        assert_eq!((c.message_encoding.as_str(), c.schema_encoding.as_str()), ("protobuf", "protobuf"), "{}", c.topic);
    }
    for m in &log.messages {
        decoded += usize::from(encode::deliver(m, &mut Nothing).unwrap_or_else(|e| panic!("{e}")));
    }
    assert!(decoded > 10_000, "{decoded} rig messages");
    let names: Vec<&str> = log.channels.iter().map(|c| c.schema_name.as_str()).collect();
    assert!(names.contains(&"foxglove.SceneUpdate") && names.contains(&"foxglove.FrameTransform"), "{names:?}");
    assert!(log.metadata["rig.run"]["scenario"].contains("[plant.quadrotor]"));
    assert!(!log.metadata["rig.run"]["git_revision"].is_empty());
    // rig report on the log alone gives the summary the run printed.
    let json = dir.join("report.json");
    let rep = rig(&["report", dir.join("run.mcap").to_str().unwrap(), "--json", json.to_str().unwrap()]);
    assert!(rep.status.success(), "{}", String::from_utf8_lossy(&rep.stderr));
    assert_eq!(without_wall(&json), without_wall(&dir.join("summary.json")));
    // And its plots, with the bundled font (no system font stack).
    for png in ["position.png", "attitude.png", "rotors.png", "phase_pitch.png"] {
        let bytes = std::fs::read(dir.join(png)).unwrap_or_else(|_| panic!("{png} missing"));
        assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 20_000, "{png}: {} bytes", bytes.len());
    }
}

#[test]
fn lockstep_report_equals_the_live_summary() {
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("lockstep");
    let out = rig(&["run", "--mode", "lockstep", "--duration", "2", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json = dir.join("report.json");
    let rep = rig(&["report", dir.join("run.mcap").to_str().unwrap(), "--json", json.to_str().unwrap()]);
    assert!(rep.status.success(), "{}", String::from_utf8_lossy(&rep.stderr));
    let (mut a, mut b) = (without_wall(&json), without_wall(&dir.join("summary.json")));
    // Identical apart from the timing section's per-process machine stats, which the live recorder
    // and the report see alike, and the settings: compare the control figures exactly.
    for v in [&mut a, &mut b] {
        v.as_object_mut().unwrap().remove("timing");
    }
    assert_eq!(a, b);
}

#[test]
fn a_killed_recorder_leaves_a_readable_log_that_recovers() {
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("killed");
    let run_id = format!("killrec-{}", std::process::id());
    let child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", "--duration", "20", "--run-id", &run_id, "--out", dir.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Until the log holds a second of flight (flushed at least once a second; a loaded machine
    // starts the run late), then one more flush.
    let states_in = |bytes: &[u8]| {
        read(bytes).map_or(0, |log| {
            let name = rig_contract::topic::PLANT_STATE.name();
            log.messages.iter().filter(|m| rig_recorder::read::same_topic(&m.topic, &name)).count()
        })
    };
    let waited = std::time::Instant::now();
    while states_in(&std::fs::read(dir.join("run.mcap")).unwrap_or_default()) < 1000 {
        assert!(waited.elapsed().as_secs() < 60, "no second of flight logged in 60 s");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    std::thread::sleep(std::time::Duration::from_millis(1100));
    let recorder = crate::rig::pids_with(&["recorder", "--run-id", &run_id]);
    assert_eq!(recorder.len(), 1, "{recorder:?}");
    // SAFETY: killing a process this test's rig started.
    unsafe { libc::kill(recorder[0], libc::SIGKILL) };
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("recorder exited: killed by SIGKILL"));
    let log_path = dir.join("run.mcap");
    let log = read(&std::fs::read(&log_path).unwrap()).unwrap();
    assert_eq!(log.outcome.state, rig_recorder::read::LogState::Unfinished, "{}", log.outcome.describe());
    let states = log
        .messages
        .iter()
        .filter(|m| rig_recorder::read::same_topic(&m.topic, &rig_contract::topic::PLANT_STATE.name()))
        .count();
    assert!(states >= 1000, "only {states} states survived");
    let rep = rig(&["report", log_path.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&rep.stdout);
    assert!(rep.status.success() && text.contains("was not finished"), "{text}");
    let fixed = dir.join("fixed.mcap");
    let rec = rig(&["recover", log_path.to_str().unwrap(), "-o", fixed.to_str().unwrap()]);
    assert!(rec.status.success(), "{}", String::from_utf8_lossy(&rec.stderr));
    let again = read(&std::fs::read(&fixed).unwrap()).unwrap();
    assert!(again.finished);
    assert_eq!(again.messages.len(), log.messages.len());
    assert_eq!(again.metadata["rig.recovered"]["was_finished"], "false");
}

#[test]
fn unwritable_and_full_outputs_fail_clearly_before_the_run() {
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    for cmd in ["sim", "run"] {
        let out = rig(&[cmd, "--out", "/dev/null/run", "--duration", "1"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd}: {err}");
        assert!(
            err.contains("cannot create the run folder /dev/null/run") && !err.contains("panicked"),
            "{cmd}: {err}"
        );
    }
    // A full disk: the log is /dev/full.
    for cmd in ["sim", "run"] {
        let dir = out_dir(&format!("full-{cmd}"));
        std::fs::create_dir_all(&dir).unwrap();
        std::os::unix::fs::symlink("/dev/full", dir.join("run.mcap")).unwrap();
        let started = std::time::Instant::now();
        let out = rig(&[cmd, "--out", dir.to_str().unwrap(), "--duration", "5"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_ne!(out.status.code(), Some(0), "{cmd}: {err}");
        assert!(err.contains("No space left on device") && !err.contains("panicked"), "{cmd}: {err}");
        assert!(started.elapsed().as_secs_f64() < 4.0, "{cmd}: should fail before the 5 s run");
    }
}

#[test]
fn a_realtime_run_beside_a_cpu_hog_on_both_cores_loses_no_message() {
    let _one = crate::rig::ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let hogs: Vec<_> = (0..2)
        .map(|core| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let _ = rig_runtime::rt::apply(&rig_runtime::rt::RtRequest { core: Some(core), ..Default::default() });
                let mut x = 0u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let dir = out_dir("hog");
    let out = rig(&["run", "--duration", "3", "--out", dir.to_str().unwrap()]);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for h in hogs {
        h.join().unwrap();
    }
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = rig_metrics::Summary::from_json(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let t = s.timing.unwrap();
    assert_eq!(t.messages_lost_total, 0, "{:?}", t.messages_lost);
    assert!(t.processes["attitude-ctl"].cycles > 2500);
}

#[test]
fn report_compare_puts_runs_side_by_side() {
    let base = out_dir("compare");
    let mut logs = vec![];
    for name in ["ch7-csmc-worst", "pid-table-7.3-worst"] {
        let dir = base.join(name);
        let scenario = crate::common::scenario_path(name);
        let out = rig(&["sim", scenario.to_str().unwrap(), "--duration", "2", "--out", dir.to_str().unwrap()]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        logs.push(dir.join("run.mcap").display().to_string());
    }
    let cmp = base.join("cmp");
    let out = rig(&["report", "--compare", &logs[0], &logs[1], "--out", cmp.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = std::fs::read_to_string(cmp.join("compare.md")).unwrap();
    assert!(
        table.contains("ch7-csmc-worst") && table.contains("pid-table-7.3-worst") && table.contains("| x rms error |"),
        "{table}"
    );
    // Every figure with its unit, and the step read against the reference.
    let row = |label: &str| table.lines().find(|l| l.starts_with(&format!("| {label} |"))).unwrap_or_default();
    let (error, roll) = (row("x final error"), row("roll rms error"));
    assert!(error.matches(" m |").count() == 2 && roll.matches(" deg |").count() == 2, "{table}");
    assert!(row("x overshoot past the reference").ends_with(" % |"), "{table}");
    assert!(!row("x settling (2 % around the reference)").is_empty(), "{table}");
    for png in ["compare_x.png", "compare_pitch_error.png"] {
        assert!(std::fs::read(cmp.join(png)).unwrap().starts_with(b"\x89PNG"));
    }
}
