//! `rig check` and the checks before a run on the mistakes only the CLI can see (decision 0027):
//! a sweep's names, verdict metrics, warnings and `--strict`; and every shipped scenario and sweep
//! clean under `--strict`. The scenario-level table is `contract/src/scenario/mistakes.rs`.
//! Nothing here flies: each refusal comes before the run.

use std::path::{Path, PathBuf};

use crate::common::{fresh_dir, rig};

fn repo(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// The shipped sweep `name`, with `from -> to` applied and its relative paths made absolute.
fn sweep_with(dir: &Path, name: &str, from: &str, to: &str) -> PathBuf {
    let src = std::fs::read_to_string(repo(&format!("sweeps/{name}.toml"))).unwrap();
    assert!(src.contains(from), "{name} has no `{from}`");
    let scenarios = format!("{}/", repo("scenarios").display());
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, src.replace(from, to).replace("../scenarios/", &scenarios)).unwrap();
    p
}

/// The default scenario with `extra` appended (or `from -> to` applied).
fn scenario_with(dir: &Path, tag: &str, from: &str, to: &str, extra: &str) -> PathBuf {
    let src = std::fs::read_to_string(repo("scenarios/default.toml")).unwrap();
    assert!(src.contains(from));
    let p = dir.join(format!("{tag}.toml"));
    std::fs::write(&p, src.replace(from, to) + extra).unwrap();
    p
}

fn check(args: &[&Path], strict: bool) -> (bool, String, String) {
    let mut a: Vec<&str> = vec!["check"];
    if strict {
        a.push("--strict");
    }
    a.extend(args.iter().map(|p| p.to_str().unwrap()));
    let o = rig(&a);
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into(), String::from_utf8_lossy(&o.stderr).into())
}

#[test]
fn a_sweeps_names_resolve_or_are_named_with_the_closest() {
    let d = fresh_dir("mistakes-sweep");
    let mc = "monte-carlo-pid-vs-csmc";
    let rows: &[(&str, &str, &str, &str)] = &[
        // The motivating bug: this value's runs flew the base's CSMC labelled as PID.
        (
            mc,
            r#"take = ["attitude", "position"]"#,
            r#"take = ["atitude", "position"]"#,
            "axis.0.values.0.take.0 (axis `controller`, value `PID`): `atitude`: the scenario has no field `atitude` (did you mean `attitude`?)",
        ),
        (
            mc,
            r#"take = ["attitude", "position"]"#,
            r#"take = ["attitude.lwa", "position"]"#,
            "`attitude` has no field `lwa` (did you mean `law`?)",
        ),
        (
            mc,
            r#"[axis.values.set."noise.attitude".drop]"#,
            r#"[axis.values.set."noise.atitude".drop]"#,
            "axis.1.values.1.set.\"noise.atitude\" (axis `noise`, value `heavy`): `noise.atitude`: `noise` has no field `atitude` (did you mean `attitude`?)",
        ),
        (
            "eps-vs-period-and-delay",
            r#"set = { "attitude.rate_hz" = 500 }"#,
            r#"set = { "attitude.rate_hzz" = 500 }"#,
            "has no field `rate_hzz` (did you mean `rate_hz`?)",
        ),
        (
            "eps-vs-period-and-delay",
            r#"[axis.values.set."attitude.law".ch7]
roll = { a = 6.0, k1 = 10.0, k2 = 2.4, eps = 0.025 }"#,
            r#"[axis.values.set."attitude.law".hc7]
roll = { a = 6.0, k1 = 10.0, k2 = 2.4, eps = 0.025 }"#,
            "unknown variant `hc7`",
        ),
        (
            mc,
            r#"series = "controller""#,
            r#"series = "controler""#,
            "plot.series: no axis is called `controler` (did you mean `controller`?); the axes: controller, noise",
        ),
        (mc, r#"x = "noise""#, r#"x = "nosie""#, "plot.x: no axis is called `nosie` (did you mean `noise`?)"),
        (
            mc,
            "seeds = 1\n",
            "seeds = 1\ntrack = \"pitsh\"\n",
            "track: `pitsh` is not a plant axis (did you mean `pitch`?); the axes: x, y, z, roll, pitch, yaw",
        ),
    ];
    for (i, (name, from, to, want)) in rows.iter().enumerate() {
        let sub = d.join(i.to_string());
        std::fs::create_dir_all(&sub).unwrap();
        let (ok, _, err) = check(&[&sweep_with(&sub, name, from, to)], false);
        assert!(!ok && err.contains(want), "row {i}: want {want}\ngot {err}");
    }
}

#[test]
fn verdict_metrics_resolve_before_the_run() {
    let d = fresh_dir("mistakes-verdict");
    let typo = scenario_with(&d, "typo", "", "", "\n[[verdicts]]\nmetric = \"axes.x.rms_eror\"\nmax = 0.1\n");
    let (ok, _, err) = check(&[&typo], false);
    assert!(!ok, "{err}");
    assert!(
        err.contains(
            "verdicts.0.metric: no figure `axes.x.rms_eror`: `axes.x` has no `rms_eror` (did you mean `rms_error`?)"
        ),
        "{err}"
    );
    let golden = scenario_with(&d, "golden", "", "", "\n[golden]\ntolerance = { \"axis.x.rms_error\" = 0.01 }\n");
    let (ok, _, err) = check(&[&golden], false);
    assert!(
        !ok && err.contains("golden.tolerance.axis.x.rms_error: no figure") && err.contains("(did you mean `axes`?)"),
        "{err}"
    );
    // `rig sim` refuses it before it flies: no run folder is made.
    let out = d.join("run");
    let o = rig(&["sim", typo.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("no figure `axes.x.rms_eror`") && !out.exists(), "{err}");
}

#[test]
fn warnings_go_on_and_strict_stops() {
    let d = fresh_dir("mistakes-strict");
    let fine = scenario_with(&d, "one-ns", "step_ns = 100_000", "step_ns = 1", "");
    let (ok, out, err) = check(&[&fine], false);
    assert!(ok, "{err}");
    assert!(out.contains("one-ns.toml: ok"), "{out}");
    assert!(
        err.contains("rig: warning: ")
            && err.contains("plant.quadrotor.timing.step_ns: 10 s in steps of 1 ns is 1.0e10 plant steps: about"),
        "{err}"
    );
    let (ok, _, err) = check(&[&fine], true);
    assert!(!ok && err.contains("(a warning; --strict makes it an error)"), "{err}");
    // The run refuses the same under --strict, before it makes its folder.
    let out = d.join("run");
    let o = rig(&["sim", fine.to_str().unwrap(), "--strict", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("microseconds meant?") && !out.exists());
    // A sweep says a warning once with the cells it holds for, not once per cell.
    let sweep = sweep_with(
        &d,
        "eps-vs-period-and-delay",
        r#"set = { "schedule.actuation_delay_steps" = 40 }"#,
        r#"set = { "schedule.actuation_delay_steps" = 1000 }"#,
    );
    let (ok, _, err) = check(&[&sweep], false);
    assert!(ok, "{err}");
    assert_eq!(err.matches("longer than the watchdog (50 ms)").count(), 1, "{err}");
    assert!(err.contains("15 of 75 cells, the first 0004 (period=1 ms, eps=0.0125, delay=4 ms)"), "{err}");
    let (ok, _, err) = check(&[&sweep], true);
    assert!(!ok && err.contains("15 of 75 cells") && err.contains("--strict makes it an error"), "{err}");
}

#[test]
fn every_shipped_scenario_and_sweep_passes_strict() {
    let mut files = vec![];
    for dir in ["scenarios", "sweeps"] {
        for e in std::fs::read_dir(repo(dir)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                files.push(p);
            }
        }
    }
    files.sort();
    assert!(files.len() > 30, "{files:?}");
    // Every one passes today, so none carries a comment saying why not (decision 0027).
    let refs: Vec<&Path> = files.iter().map(PathBuf::as_path).collect();
    let (ok, out, err) = check(&refs, true);
    assert!(ok, "{err}");
    assert!(err.is_empty(), "{err}");
    assert_eq!(out.lines().filter(|l| l.contains(": ok")).count(), files.len(), "{out}");
}

/// Issue 25: a step at 1000 s of a 10 s run passed `rig check` and never happened. In the
/// scenario as written it is an error; a run shortened on purpose (`--duration 1`, which cuts off
/// the default's step at 1 s) only warns, and flies.
#[test]
fn a_time_past_the_end_is_an_error_as_written_and_a_warning_when_shortened() {
    let d = fresh_dir("mistakes-late-step");
    let late = scenario_with(&d, "late-step", "at_s = 1.0", "at_s = 1000.0", "");
    let (ok, out, err) = check(&[&late], false);
    assert!(!ok && !out.contains("ok"), "{out}{err}");
    assert!(err.contains("reference.step.at_s: 1000 s is not inside the run (duration_s = 10 s)"), "{err}");
    let o = rig(&["sim", "--duration", "1", "--no-log"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("rig: warning: ") && err.contains("reference.step.at_s: 1 s is not inside the run"), "{err}");
}
