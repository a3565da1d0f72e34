//! External loops (docs/contract.md): a process that is not the rig's flies a loop, started by
//! the user or by the rig (`--external-cmd`), in realtime and in lockstep, where the plant tells
//! it each release. The Rust example (examples/external-attitude) is the process here; the Python
//! one has its own tests (tests/python_attitude.rs).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rig_contract::msg::*;
use rig_contract::topic;

use crate::common::*;
use crate::rig::{ONE_RIG_AT_A_TIME, pids_with};

/// examples/external-attitude, built with the workspace into the same folder as rig.
fn example() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_BIN_EXE_rig")).with_file_name("external-attitude");
    assert!(p.exists(), "{} is not built: `cargo test --workspace` builds it", p.display());
    p
}

fn with_faults(dir: &Path, extra: &str) -> PathBuf {
    let src = std::fs::read_to_string(scenario_path("default")).unwrap();
    let path = dir.join("scenario.in.toml");
    std::fs::write(&path, format!("{src}\n{extra}")).unwrap();
    path
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Injected faults in both loops: drops, stale inputs, delays that move effects.
const FAULTS: &str = r#"
[noise.attitude.drop]
pattern = { probability = 0.05 }
[noise.attitude.stale_input]
cycles = 2
pattern = { bursts = { mean_gap_ms = 150, mean_length_ms = 30 } }
[noise.attitude.compute_delay]
delay = { exponential = { mean_us = 300 } }
pattern = { probability = 0.3 }
[noise.position.compute_delay]
delay = { exponential = { mean_us = 4000 } }
pattern = { probability = 0.3 }
"#;

#[test]
fn an_external_attitude_loop_in_lockstep_flies_the_built_in_flight_bit_for_bit() {
    lockstep_equals_the_built_in_loop("attitude", &example(), FAULTS);
}

#[test]
fn an_external_position_loop_in_lockstep_flies_the_built_in_flight_bit_for_bit() {
    lockstep_equals_the_built_in_loop("position", &example().with_file_name("external-position"), FAULTS);
}

#[test]
fn plant_side_events_and_sensors_apply_to_an_external_loop() {
    // A gust on the timeline, and the loops flying on the estimator's state (`[sensors]`, the
    // mocap scenario's): the external loop reads `estimator/state` and still flies the same flight.
    let mocap = std::fs::read_to_string(scenario_path("sensors-mocap")).unwrap();
    let sensors = &mocap[mocap.find("[sensors]").expect("a [sensors] section")..];
    let extra =
        format!("{sensors}\n[[events]]\nat_s = 0.5\ngust = {{ peak_m_s2 = [1.5, -1.0, 0.0], duration_s = 0.4 }}\n");
    lockstep_equals_the_built_in_loop("attitude", &example(), &extra);
}

/// The same scenario, faults in both loops, flown in lockstep by the rig's own loops and with
/// `which` loop external (`program`): the same plant states and commands, bit for bit.
fn lockstep_equals_the_built_in_loop(which: &str, program: &Path, extra: &str) {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir(&format!("external-lockstep-{which}-{}", extra.len()));
    let scenario = with_faults(&dir, extra);
    let scenario = scenario.to_str().unwrap();
    let (own, ext) = (dir.join("own"), dir.join("ext"));
    let base = ["run", scenario, "--mode", "lockstep", "--duration", "2", "--out"];
    let out = rig(&[&base[..], &[own.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let out = rig(&[
        &base[..],
        &[ext.to_str().unwrap(), "--external", which, "--external-timeout", "30", "--external-cmd"],
        &[program.to_str().unwrap()],
    ]
    .concat());
    let err = stderr(&out);
    assert!(out.status.success(), "{err}");
    assert!(err.contains(&format!("started the external {which} loop")), "{err}");
    // Its output is kept in the run folder.
    let said = std::fs::read_to_string(ext.join(format!("external-{which}.log"))).unwrap();
    assert!(said.contains("joined run") && said.contains("answers"), "{said}");

    // The same states and the same commands, bit for bit, faults and all.
    let states = |d: &Path| -> Vec<PlantState> {
        rig_recorder::read_topic(&std::fs::read(d.join("run.mcap")).unwrap(), &topic::PLANT_STATE).unwrap()
    };
    // (Wall-clock stamps aside: lockstep runs share everything else.)
    let unstamped = |xs: Vec<PlantState>| -> Vec<PlantState> {
        xs.into_iter()
            .map(|mut x| {
                x.header.mono_time_ns = 0;
                x
            })
            .collect()
    };
    let (a, b) = (unstamped(states(&own)), unstamped(states(&ext)));
    assert_eq!(a.len(), 2001);
    if let Some(i) = (0..a.len()).find(|&i| bits(&a[i..=i]) != bits(&b[i..=i])) {
        let c = |d: &Path| -> Vec<RotorCommand> {
            rig_recorder::read_topic(&std::fs::read(d.join("run.mcap")).unwrap(), &topic::ROTOR_COMMAND).unwrap()
        };
        let (x, y) = (c(&own), c(&ext));
        let j = x.iter().zip(&y).position(|(p, q)| {
            p.rotor_rpm != q.rotor_rpm || p.source_state_seq != q.source_state_seq || p.setpoint_seq != q.setpoint_seq
        });
        panic!(
            "state {i} differs: {:?}\nvs {:?}\nfirst command diff {j:?}: {:?}\nvs {:?}",
            a[i],
            b[i],
            j.map(|j| x[j]),
            j.map(|j| y[j])
        );
    }
    let commands = |d: &Path| -> Vec<[f64; 4]> {
        let c: Vec<RotorCommand> =
            rig_recorder::read_topic(&std::fs::read(d.join("run.mcap")).unwrap(), &topic::ROTOR_COMMAND).unwrap();
        c.iter().map(|c| c.rotor_rpm).collect()
    };
    let (ca, cb) = (commands(&own), commands(&ext));
    if extra.contains("[noise.attitude.drop]") {
        assert!(ca.len() > 1800 && ca.len() < 2000, "{} commands: the drops took some", ca.len());
    } else {
        assert_eq!(ca.len(), 2000);
    }
    assert_eq!(
        ca.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>(),
        cb.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Starts a long lockstep run with the example as its external loop; returns the launcher and
/// the example's pid once it joined.
// The child goes back to the caller, which waits for it (`finish`).
#[allow(clippy::zombie_processes)]
fn long_run_with_the_example(dir: &Path, timeout_s: &str) -> (std::process::Child, i32) {
    let example = example();
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", "--mode", "lockstep", "--duration", "600", "--out"])
        .arg(dir)
        .args(["--external", "attitude", "--external-timeout", timeout_s, "--external-cmd"])
        .arg(&example)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let said = std::fs::read_to_string(dir.join("external-attitude.log")).unwrap_or_default();
        let pids = pids_with(&[example.to_str().unwrap(), "--run-id", dir.to_str().unwrap()]);
        if said.contains("joined run") && pids.len() == 1 {
            // Flying: a second in.
            std::thread::sleep(Duration::from_secs(1));
            return (launcher, pids[0]);
        }
        if Instant::now() > until {
            let _ = launcher.kill();
            let _ = launcher.wait();
            panic!("the external loop did not join: {said}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn finish(mut launcher: std::process::Child, within: Duration) -> (Option<i32>, String, Duration) {
    let t = Instant::now();
    let mut err = String::new();
    let mut pipe = launcher.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        std::io::Read::read_to_string(&mut pipe, &mut err).unwrap();
        err
    });
    loop {
        if let Some(st) = launcher.try_wait().unwrap() {
            return (st.code(), reader.join().unwrap(), t.elapsed());
        }
        if t.elapsed() > within {
            let _ = launcher.kill();
            panic!("the run did not end within {within:?}: {}", reader.join().unwrap());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn an_external_loop_that_dies_mid_run_is_named_at_once() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir("external-dies");
    let (launcher, pid) = long_run_with_the_example(&dir.join("run"), "120");
    // SAFETY: a child of the launcher this test started.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    // Named by the supervision, not after the 120 s answer timeout.
    let (code, err, took) = finish(launcher, Duration::from_secs(60));
    assert_eq!(code, Some(3), "{err}");
    assert!(
        err.contains("the external attitude loop (`")
            && err.contains("external-attitude.log")
            && err.contains("SIGKILL"),
        "{err}"
    );
    assert!(took < Duration::from_secs(30), "{took:?}");
    // What was recorded stays: the log and the process's output.
    assert!(dir.join("run").join("run.mcap").exists());
    assert!(dir.join("run").join("external-attitude.log").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_external_loop_that_stalls_in_lockstep_fails_the_run_after_its_timeout() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir("external-stalls");
    let (launcher, pid) = long_run_with_the_example(&dir.join("run"), "2");
    // SAFETY: as above; stopped, not killed: alive and silent.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let (code, err, took) = finish(launcher, Duration::from_secs(60));
    unsafe { libc::kill(pid, libc::SIGCONT) };
    assert_eq!(code, Some(3), "{err}");
    assert!(err.contains("no rotor command from the external attitude loop") && err.contains("within 2 s"), "{err}");
    assert!(took < Duration::from_secs(30), "{took:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_command_that_cannot_start_or_exits_before_joining_is_named() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir("external-bad-cmd");
    let o = dir.join("a");
    let out = rig(&[
        "run",
        "--mode",
        "lockstep",
        "--out",
        o.to_str().unwrap(),
        "--external",
        "attitude",
        "--external-cmd",
        "/nonexistent/controller",
        "--gain",
        "2",
    ]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("cannot start the external attitude loop's command `/nonexistent/controller`"), "{err}");
    let o = dir.join("b");
    let out = rig(&["run", "--out", o.to_str().unwrap(), "--external", "attitude", "--external-cmd", "/bin/false"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("the external attitude loop (`/bin/false")
            && err.contains("exited before the run started: exit code 1"),
        "{err}"
    );
    // Without saying which loop.
    let out = rig(&["run", "--out", o.to_str().unwrap(), "--external-cmd", "/bin/true"]);
    assert!(stderr(&out).contains("--external attitude"), "{}", stderr(&out));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn what_an_external_loop_cannot_do_is_refused_with_the_reason() {
    let dir = fresh_dir("external-refused");
    // `rig sim` flies every loop itself.
    let p = with_faults(&dir, "[external.attitude]\ncommand = [\"./my-controller\"]\n");
    let out = rig(&["sim", p.to_str().unwrap(), "--out", dir.join("sim").to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("[external] attitude loop") && err.contains("rig run --mode lockstep"), "{err}");
    // A controller event changes a law the rig does not run.
    let p = with_faults(
        &dir,
        "[external.attitude]\n[[events]]\nat_s = 1.0\ncontroller = { set = { \"attitude.law.ch7.roll.k1\" = 12.0 } }\n",
    );
    let out = rig(&["check", p.to_str().unwrap()]);
    let err = format!("{}{}", String::from_utf8_lossy(&out.stdout), stderr(&out));
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("events.0.controller") && err.contains("that loop is external"), "{err}");
    // Plant-side events and sensors stay allowed.
    let p = with_faults(
        &dir,
        "[external.attitude]\n[[events]]\nat_s = 1.0\ngust = { peak_m_s2 = [1.0, 0.0, 0.0], duration_s = 0.5 }\n",
    );
    let out = rig(&["check", p.to_str().unwrap()]);
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), stderr(&out));
    // An unknown field of [external] is refused like any other.
    let p = with_faults(&dir, "[external.attitude]\ncmd = [\"x\"]\n");
    let out = rig(&["check", p.to_str().unwrap()]);
    let err = format!("{}{}", String::from_utf8_lossy(&out.stdout), stderr(&out));
    assert!(!out.status.success() && err.contains("cmd"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_sweep_puts_an_external_loop_through_the_same_noise_matrix() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir("external-sweep");
    let file = dir.join("ext.toml");
    let sweep = format!(
        r#"name = "ext"
base = "{}"
mode = "lockstep"
duration_s = 1.0

[[axis]]
name = "controller"
[[axis.values]]
name = "built-in"
[[axis.values]]
name = "external"
set = {{ "external.attitude.command" = ["{}"] }}

[[axis]]
name = "noise"
[[axis.values]]
name = "none"
[[axis.values]]
name = "drops"
set = {{ "noise.attitude.drop.pattern" = {{ probability = 0.1 }} }}
"#,
        scenario_path("default").display(),
        example().display()
    );
    std::fs::write(&file, sweep).unwrap();
    let f = file.to_str().unwrap();
    // `rig check` of the sweep shows what each cell starts.
    let out = rig(&["check", f]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{said}{}", stderr(&out));
    assert!(
        said.contains("4 runs, lockstep mode")
            && said.contains("external attitude loop: ")
            && said.contains("(2 cells, 0002 to 0003)"),
        "{said}"
    );
    // `sim` mode cannot have it, and says why.
    let out = rig(&["sweep", f, "--mode", "sim", "--out", dir.join("sim").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("controller=external") && stderr(&out).contains("mode = \"lockstep\""),
        "{}",
        stderr(&out)
    );
    // In lockstep the external law flies the built-in's flights, faults included, bit for bit.
    let o = dir.join("out");
    let out = rig(&["sweep", f, "--out", o.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let csv = std::fs::read_to_string(o.join("runs.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 4, "{csv}");
    let figures = |r: &[&str]| r[7..14].join(",");
    assert_eq!(figures(&rows[0]), figures(&rows[2]), "{csv}");
    assert_eq!(figures(&rows[1]), figures(&rows[3]), "{csv}");
    assert_ne!(figures(&rows[0]), figures(&rows[1]), "the drops changed nothing: {csv}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A loop command (a shell script) that leaves a `sleep` in its process group and one in a
/// session of its own, prints more than its log keeps, then runs the example (`exec`) or
/// fails (`exit 7`) before joining. The sleeps are told apart by a duration of this test's own.
fn careless_loop(dir: &Path, then: &str) -> (PathBuf, [String; 2]) {
    let pid = std::process::id();
    let sleeps = [format!("300.{pid}1"), format!("300.{pid}2")];
    let script = dir.join("careless-loop.sh");
    std::fs::write(
        &script,
        format!("#!/bin/sh\nsleep {} &\nsetsid sleep {} &\nhead -c 17000000 /dev/zero\n{then}\n", sleeps[0], sleeps[1]),
    )
    .unwrap();
    std::fs::set_permissions(&script, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    (script, sleeps)
}

fn left_running(sleeps: &[String; 2]) -> Vec<i32> {
    sleeps.iter().flat_map(|s| pids_with(&["sleep", s])).collect()
}

/// Issue 26: a child the loop forked (`sleep 300`), in its own session or in the loop's process
/// group, survived the run, and the loop's output was unbounded.
#[test]
fn what_an_external_loop_starts_ends_with_the_run_and_its_output_is_capped() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir("external-careless");
    let (script, sleeps) = careless_loop(&dir, &format!("exec {} \"$@\"", example().display()));
    let o = dir.join("run");
    let out = rig(&[
        "run",
        "--mode",
        "lockstep",
        "--duration",
        "1",
        "--out",
        o.to_str().unwrap(),
        "--external",
        "attitude",
        "--external-cmd",
        script.to_str().unwrap(),
    ]);
    let err = stderr(&out);
    let survivors = left_running(&sleeps);
    for pid in &survivors {
        // SAFETY: a process this test's loop started.
        unsafe { libc::kill(*pid, libc::SIGKILL) };
    }
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(survivors.is_empty(), "left running: {survivors:?}\n{err}");
    // Told by the launcher and echoed by the recorder, each line whole.
    let warnings: Vec<&str> = err.lines().collect();
    let said = |text: &str| warnings.iter().find(|w| w.contains(text)).map(|w| w.to_string());
    assert!(said("ended 1 process the run's processes left running").is_some(), "{warnings:?}");
    let note = said("the external attitude loop wrote 16.21 MiB of output: ").unwrap_or_else(|| panic!("{warnings:?}"));
    // The script's 17,000,000 bytes and what the example prints after them.
    let dropped: u64 = note
        .split("keeps the first 16.00 MiB, the other ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next()?.parse().ok())
        .unwrap_or_else(|| panic!("{note}"));
    assert!((17_000_000 - (16 << 20)..17_010_000 - (16 << 20)).contains(&dropped), "{note}");
    assert_eq!(std::fs::metadata(o.join("external-attitude.log")).unwrap().len(), 16 << 20);
    // Said in the summary, and in the log's events: the recorder finishes after the launcher spoke.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(o.join("summary.json")).unwrap()).unwrap();
    let left = &summary["leftovers"];
    assert_eq!(left["processes_ended"], 1, "{summary}");
    assert_eq!(left["output_dropped"][0]["file"], "external-attitude.log", "{summary}");
    assert_eq!(left["output_dropped"][0]["kept_bytes"], 16u64 << 20, "{summary}");
    assert_eq!(left["output_dropped"][0]["dropped_bytes"], dropped, "{summary}");
    let events = rig_recorder::read_topic(&std::fs::read(o.join("run.mcap")).unwrap(), &topic::EVENTS).unwrap();
    let texts: Vec<&str> = events.iter().map(|e| e.text()).collect();
    assert!(texts.iter().any(|t| t.contains("ended 1 process the run's processes left running")), "{texts:?}");
    assert!(texts.iter().any(|t| t.contains("the external attitude loop wrote 16.21 MiB of output")), "{texts:?}");
    // A loop that fails before it joins leaves nothing behind either.
    let (script, sleeps) = careless_loop(&dir, "exit 7");
    let out = rig(&[
        "run",
        "--out",
        dir.join("failed").to_str().unwrap(),
        "--external",
        "attitude",
        "--external-cmd",
        script.to_str().unwrap(),
    ]);
    let err = stderr(&out);
    let survivors = left_running(&sleeps);
    for pid in &survivors {
        // SAFETY: as above.
        unsafe { libc::kill(*pid, libc::SIGKILL) };
    }
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("exited before the run started: exit code 7"), "{err}");
    assert!(survivors.is_empty(), "left running: {survivors:?}\n{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
