//! The machine's floor: `rig baseline` and `rig run --baseline`. Only what holds on a loaded
//! 2-core machine is asserted (every part measured, counts add up, percentiles ordered, the log
//! and the summary agree), never a latency bound.

use std::path::Path;
use std::process::{Command, Output};

use rig_contract::msg::Role;
use rig_machine::baseline::{BASELINE_SCHEMA, Baseline};
use rig_metrics::Summary;
use rig_metrics::baseline::BASELINE_METADATA;
use rig_metrics::baseline::Floors;
use rig_metrics::timing::Percentiles;

use crate::common::{fresh_dir, preset, rig};
use crate::rig::ONE_RIG_AT_A_TIME;

fn out_dir(tag: &str) -> std::path::PathBuf {
    fresh_dir(&format!("baseline-{tag}"))
}

fn ok(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    stdout
}

fn ordered(p: &Percentiles, what: &str) {
    assert!(p.count > 0, "{what}: no samples");
    assert!(p.p50_us > 0.0 && p.p50_us <= p.p99_us && p.p99_us <= p.p999_us && p.p999_us <= p.max_us, "{what}: {p:?}");
}

fn read_summary(path: &Path) -> Summary {
    Summary::from_json(&std::fs::read_to_string(path).unwrap()).expect("a summary")
}

#[test]
fn rig_baseline_measures_every_part() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("cli");
    let json = dir.join("baseline.json");
    let stdout = ok(&rig(&["baseline", "--seconds", "1", "--json", json.to_str().unwrap()]));
    for part in ["wake latency", "round trip", "bare iceoryx2 channel", "cyclictest"] {
        assert!(stdout.contains(part), "no `{part}` in:\n{stdout}");
    }
    let b: Baseline = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).expect("the JSON decodes");
    assert_eq!((b.schema.as_str(), b.seconds_per_part), (BASELINE_SCHEMA, 1.0));
    assert_eq!(b.cpu_dma_latency.requested_us, None, "the default scenario leaves PM QoS alone");
    assert!((0.0..=1.0).contains(&b.steal_share) && (0.0..=1.0).contains(&b.busy_share), "{b:?}");

    // One probe per loop, placed and paced as the loop; every release of the second accounted for.
    let s = preset("default");
    let t = s.timing();
    let cores = rig_runtime::placement::cores();
    let roles: Vec<&str> = b.wake.iter().map(|w| w.role.as_str()).collect();
    assert_eq!(roles, ["plant", "attitude-ctl", "position-ctl"]);
    for (w, (role, period_ns)) in b.wake.iter().zip([
        (Role::Plant, t.plant_period_ns),
        (Role::Attitude, t.attitude_period_ns),
        (Role::Position, t.position_period_ns.unwrap()),
    ]) {
        let p = rig_runtime::placement::resolve(&s, role, cores);
        assert_eq!((Some(w.core), w.priority), (p.rt.core, p.rt.fifo_priority), "{w:?}");
        assert_eq!(w.period_us, period_ns as f64 / 1000.0);
        ordered(&w.latency, &w.role);
        assert_eq!(w.latency.count + w.missed_periods, 1_000_000_000 / period_ns, "{w:?}");
        assert!(w.stalls_over_1ms <= w.latency.count);
    }

    // cyclictest at the same settings, or said to be absent.
    let installed = Command::new("cyclictest").arg("--help").output().is_ok();
    assert_eq!(b.cyclictest.installed, installed);
    if installed {
        assert_eq!(b.cyclictest.runs.len(), 3);
        for (r, w) in b.cyclictest.runs.iter().zip(&b.wake) {
            assert_eq!((&r.role, r.core, r.priority, r.period_us), (&w.role, w.core, w.priority, w.period_us));
            assert!(r.command.contains(&format!("-a {}", r.core)) && r.command.contains("--laptop"), "{r:?}");
            match &r.latency {
                Some(p) => {
                    ordered(p, &r.command);
                    assert!(r.stalls_over_1ms <= p.count);
                }
                None => assert!(r.error.is_some(), "{r:?}"),
            }
            // As root SCHED_FIFO is allowed, so cyclictest must have measured.
            if unsafe { libc::geteuid() } == 0 {
                assert!(r.latency.is_some(), "{r:?}");
            }
        }
    } else {
        assert!(b.cyclictest.note.as_deref().unwrap_or_default().contains("not installed"));
        assert!(stdout.contains("cyclictest is not installed"), "{stdout}");
    }

    // Round trips and the channel: a sample per period, or counted lost.
    let rounds = 1_000_000_000 / t.plant_period_ns;
    let same = b.round_trip.same_core.as_ref().expect("a same-core round trip");
    assert_eq!(same.cores[0], same.cores[1]);
    ordered(&same.latency, "same-core round trip");
    assert_eq!(same.latency.count + same.lost, rounds);
    if cores > 1 {
        let cross = b.round_trip.cross_core.as_ref().expect("a cross-core round trip on 2 cores");
        assert_ne!(cross.cores[0], cross.cores[1]);
        ordered(&cross.latency, "cross-core round trip");
        assert_eq!(cross.latency.count + cross.lost, rounds);
    }
    let c = &b.channel;
    assert_eq!(
        (Some(c.publisher_core), Some(c.subscriber_core)),
        (
            rig_runtime::placement::resolve(&s, Role::Plant, cores).rt.core,
            rig_runtime::placement::resolve(&s, Role::Attitude, cores).rt.core
        )
    );
    ordered(&c.latency, "channel");
    assert_eq!(c.latency.count + c.lost, rounds);
}

#[test]
fn rig_baseline_refuses_a_bad_length() {
    let out = rig(&["baseline", "--seconds", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("seconds per part"), "{out:?}");
    let out = rig(&["run", "--baseline-seconds", "1", "--duration", "0.1"]);
    assert!(!out.status.success(), "--baseline-seconds needs --baseline");
}

#[test]
fn run_with_baseline_records_the_floor_in_the_log_and_the_report_reproduces_the_ratios() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("run");
    let run = dir.join("run");
    ok(&rig(&["run", "--baseline", "--baseline-seconds", "1", "--duration", "1", "--out", run.to_str().unwrap()]));

    // The log, rewritten finished, carries both blocks and the pooled floor.
    let bytes = std::fs::read(run.join("run.mcap")).unwrap();
    let log = rig_recorder::read::read(&bytes).unwrap();
    assert_eq!(log.outcome.state, rig_recorder::read::LogState::Finished, "{}", log.outcome.describe());
    assert!(log.metadata.contains_key("rig.run") && log.metadata.contains_key("rig.end"));
    assert!(log.messages.iter().filter(|m| m.topic == "/plant/state").count() > 500);
    // The rewrite keeps the run's files attached (it used to drop them).
    let attached: Vec<&str> = log.attachments.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(attached, ["scenario.toml", "summary.json", "layout.json"]);
    let layout = std::fs::read(run.join("layout.json")).unwrap();
    assert_eq!(log.attachments[2].data, layout);
    let meta = &log.metadata[BASELINE_METADATA];
    let before: Baseline = serde_json::from_str(&meta["before"]).unwrap();
    let after: Baseline = serde_json::from_str(&meta["after"]).unwrap();
    let floors: Floors = serde_json::from_str(&meta["floor"]).unwrap();
    assert_eq!((meta["schema"].as_str(), floors.blocks, floors.seconds_per_part), (BASELINE_SCHEMA, 2, 1.0));
    for (i, w) in before.wake.iter().enumerate() {
        let f = &floors.loops[&w.role];
        assert_eq!(f.latency.count, w.latency.count + after.wake[i].latency.count, "{}: both blocks pooled", w.role);
        assert_eq!((f.core, f.priority, f.source.as_str()), (w.core, w.priority, "wake probe"));
    }

    // The summary: every loop against its floor.
    let summary = read_summary(&run.join("summary.json"));
    let b = summary.baseline.as_ref().expect("summary.json has the baseline");
    let timing = summary.timing.as_ref().unwrap();
    assert_eq!(b.loops.keys().map(String::as_str).collect::<Vec<_>>(), ["attitude-ctl", "plant", "position-ctl"]);
    for (name, l) in &b.loops {
        let wake = &timing.processes[name].wake_latency;
        assert_eq!((l.loop_p50_us, l.loop_p99_us), (wake.p50_us, wake.p99_us), "{name}");
        assert_eq!(l.floor, floors.loops[name]);
        let (r50, r99) = (l.p50_ratio.expect("a p50 ratio"), l.p99_ratio.expect("a p99 ratio"));
        assert!(r50.is_finite() && r50 > 0.0 && r99.is_finite() && r99 > 0.0, "{name}: {l:?}");
        assert!((r50 - wake.p50_us / l.floor.latency.p50_us).abs() < 1e-12, "{name}: {l:?}");
    }

    // rig report, from the log alone, gives the same figures and prints them.
    let json = dir.join("report.json");
    let stdout = ok(&rig(&["report", run.join("run.mcap").to_str().unwrap(), "--json", json.to_str().unwrap()]));
    assert!(stdout.contains("against the machine's floor"), "{stdout}");
    assert_eq!(read_summary(&json).baseline, summary.baseline);

    // A summary from before the field existed still parses.
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("baseline");
    assert_eq!(Summary::from_json(&v.to_string()).expect("an old summary parses").baseline, None);
}
