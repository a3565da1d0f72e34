//! Multi-process tests: whole rigs started with `rig run`. They run one at a time (a lock), and
//! wall-clock assertions are only what holds on a loaded 2-core machine: the loops ran and their
//! timing was recorded, never a latency bound.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

use rig_contract::msg::*;
use rig_contract::topic;
use rig_metrics::Summary;

use crate::common::*;

pub static ONE_RIG_AT_A_TIME: Mutex<()> = Mutex::new(());

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-it-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Pids of processes whose command line contains every one of `needles` (a /proc scan; no pgrep).
pub fn pids_with(needles: &[&str]) -> Vec<i32> {
    let mut out = vec![];
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else { continue };
        if pid == std::process::id() as i32 {
            continue;
        }
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else { continue };
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        if needles.iter().all(|n| cmd.contains(n)) {
            out.push(pid);
        }
    }
    out
}

fn summary(dir: &Path) -> Summary {
    Summary::from_json(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json")).expect("a summary")
}

fn mcap(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join("run.mcap")).expect("run.mcap")
}

fn write_scenario(dir: &Path, name: &str, extra: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let src = std::fs::read_to_string(scenario_path(name)).unwrap();
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, format!("{src}\n{extra}")).unwrap();
    path
}

/// Messages of a sim run, with the stamps lockstep cannot share zeroed: none (lockstep stamps
/// sim time only), so whole messages compare.
fn strip_mono<T: Copy>(xs: &[T], f: impl Fn(&mut T)) -> Vec<T> {
    xs.iter()
        .map(|x| {
            let mut x = *x;
            f(&mut x);
            x
        })
        .collect()
}

#[test]
fn lockstep_equals_sim_bit_for_bit() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    lockstep_equals_sim("default", 2.0);
    // With a battery (the whole hover, into saturation): its messages and summary too.
    let (log, rec, rig_summary, sim_summary) = lockstep_equals_sim("battery-hover", 10.0);
    let batteries: Vec<BatteryState> = rig_recorder::read_topic(&log, &topic::BATTERY).unwrap();
    assert_eq!(batteries.len(), 1001, "100 Hz for 10 s");
    let zb = |b: &mut BatteryState| b.header.mono_time_ns = 0;
    assert_eq!(bits(&strip_mono(&batteries, zb)), bits(&strip_mono(&rec.batteries, zb)), "battery states differ");
    assert!(rig_summary.battery.as_ref().is_some_and(|b| b.first_limited_at_s.is_some()), "{:?}", rig_summary.battery);
    assert_eq!(rig_summary.battery, sim_summary.battery);
    assert_eq!(rig_summary.saturation, sim_summary.saturation);
    assert!(rig_summary.saturation.share > 0.1, "{:?}", rig_summary.saturation);
}

/// `rig run --mode lockstep` of the scenario `name` for `duration_s` against `rig sim`'s flight:
/// states, commands and setpoints bit for bit, the summaries' tracking figures equal. Returns
/// the lockstep log, the sim's messages and both summaries.
fn lockstep_equals_sim(name: &str, duration_s: f64) -> (Vec<u8>, Recording, Summary, Summary) {
    let dir = out_dir(&format!("lockstep-{name}"));
    let scenario = scenario_path(name);
    let duration = duration_s.to_string();
    let out = rig(&[
        "run",
        scenario.to_str().unwrap(),
        "--mode",
        "lockstep",
        "--duration",
        &duration,
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let log = mcap(&dir);
    let states: Vec<PlantState> = rig_recorder::read_topic(&log, &topic::PLANT_STATE).unwrap();
    let commands: Vec<RotorCommand> = rig_recorder::read_topic(&log, &topic::ROTOR_COMMAND).unwrap();
    let setpoints: Vec<AttitudeSetpoint> = rig_recorder::read_topic(&log, &topic::ATTITUDE_SETPOINT).unwrap();

    let mut s = preset(name);
    s.duration_s = duration_s;
    let (rec, sim_summary, _) = fly(&s);
    assert_eq!(states.len(), rec.states.len());
    assert_eq!(commands.len(), rec.commands.len());
    // Lockstep stamps CLOCK_MONOTONIC on the plant's states; everything else is the sim's.
    let zero = |s: &mut PlantState| s.header.mono_time_ns = 0;
    assert_eq!(bits(&strip_mono(&states, zero)), bits(&strip_mono(&rec.states, zero)), "states differ");
    let zc = |c: &mut RotorCommand| c.source_state_mono_time_ns = 0;
    assert_eq!(bits(&strip_mono(&commands, zc)), bits(&strip_mono(&rec.commands, zc)), "commands differ");
    assert_eq!(bits(&setpoints), bits(&rec.setpoints), "setpoints differ");
    // And the summaries agree on every tracking figure.
    let rig_summary = summary(&dir);
    assert_eq!(serde_json::to_string(&rig_summary.axes).unwrap(), serde_json::to_string(&sim_summary.axes).unwrap());
    assert_eq!(rig_summary.timing.as_ref().unwrap().messages_lost_total, 0);
    (log, rec, rig_summary, sim_summary)
}

#[test]
fn realtime_run_tracks_its_reference_and_records_timing() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("realtime");
    let out = rig(&["run", "--duration", "4", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let s = summary(&dir);
    assert_eq!(s.mode, "realtime");
    assert!(s.divergence.is_none());
    // Bounded tracking, not exact values: the 0.5 m step is made within 0.2 m.
    let x = &s.axes["x"];
    assert!((x.final_value - 0.5).abs() < 0.2, "x ends at {}", x.final_value);
    let t = s.timing.expect("timing");
    for role in ["plant", "attitude-ctl", "position-ctl"] {
        let p = &t.processes[role];
        assert!(p.cycles > 0 && p.wake_latency.count > 0 && p.compute.count > 0, "{role}: {p:?}");
    }
    assert!(t.processes["attitude-ctl"].cycles >= 3000, "a 1 kHz loop over 4 s");
    assert!(t.sensor_to_actuator.count > 0);
    assert!(t.realtime_settings.contains_key("attitude-ctl"));
    // Every topic and message path of the run's Foxglove layout exists in this log.
    layout_paths_resolve(&dir.join("run.mcap"));
}

/// Checks the layout `rig layout` makes for a recorded log against it: each path's topic is a
/// channel and the field path resolves in its first message (a viewer copy's, whose figures may
/// be NaN, in some message; numbers are reference lines).
fn layout_paths_resolve(log_path: &Path) {
    let layout = rig_analysis::layout::for_log(log_path, None).unwrap();
    let log = rig_recorder::read::read(&std::fs::read(log_path).unwrap()).unwrap();
    let mut paths = vec![];
    for (_, cfg) in layout["configById"].as_object().unwrap() {
        for p in cfg["paths"].as_array().into_iter().flatten() {
            let value = p["value"].as_str().unwrap();
            if value.parse::<f64>().is_err() {
                paths.push(value.to_string());
            }
        }
        if let Some(x) = cfg["xAxisPath"]["value"].as_str() {
            paths.push(x.to_string());
        }
        if let Some(t) = cfg["topicToRender"].as_str() {
            paths.push(t.to_string());
        }
        for t in cfg["topics"].as_object().into_iter().flatten().map(|(k, _)| k) {
            paths.push(t.clone());
        }
    }
    assert!(paths.len() >= 30, "{paths:?}");
    for p in &paths {
        let (topic, field) = p.split_once('.').unwrap_or((p.as_str(), ""));
        let msg = log
            .messages
            .iter()
            .find(|m| m.topic == topic)
            .unwrap_or_else(|| panic!("layout topic {topic} is not in the log"));
        if field.is_empty() {
            continue;
        }
        let count = |t: &str| log.messages.iter().filter(|m| m.topic == t).count();
        if topic == rig_recorder::encode::ATTITUDE_ERROR_TOPIC {
            // The recorder's foxglove.Vector3, one per internals message: the phase portrait's x.
            assert!(["x", "y", "z"].contains(&field), "{p}");
            assert_eq!(count(topic), count("/attitude/internals"), "{p}: one per /attitude/internals message");
            continue;
        }
        if topic == rig_recorder::encode::EVENTS_TOPIC {
            // The event timeline (decision 0039): a foxglove.Log whose `message` is each label.
            assert_eq!(field, "message", "{p}");
            let lines = rig_recorder::story::read_lines(&std::fs::read(log_path).unwrap(), topic).unwrap();
            assert!(!lines.is_empty() && lines.iter().all(|l| !l.text.is_empty()), "{p}: {} labels", lines.len());
            continue;
        }
        // The recorder's viewer copies: one per source message (the phase portrait pairs by count).
        let source = match topic.strip_prefix("/viewer/timing_us/") {
            Some(role) => Some(format!("/timing/{role}")),
            None if topic == rig_recorder::encode::PHASE_TOPIC => Some("/attitude/internals".into()),
            None if topic == rig_recorder::encode::ACTUATION_US_TOPIC => Some("/plant/actuation".into()),
            None => None,
        };
        if let Some(source) = &source {
            assert_eq!(count(topic), count(source), "{p}: one per {source} message");
            // Their figures may be NaN (no previous cycle, a PID's switching line), which JSON
            // writes as null: the path holds a number in some message.
            let numbers = log.messages.iter().filter(|m| m.topic == topic).any(|m| {
                let v = rig_recorder::encode::derived_as_json(topic, &m.data).unwrap().unwrap();
                field_value(v, field, p).is_number()
            });
            assert!(numbers, "{p} holds no number in any message");
            continue;
        }
        let v = rig_message_as_json(msg).unwrap_or_else(|| panic!("{p}: not a rig topic"));
        let v = field_value(v, field, p);
        assert!(v.is_number(), "{p} is not a number: {v}");
    }
}

/// The value at `field` (`pitch.e_dot`, `position_m[0]`) of a message's JSON; panics naming
/// `path` when it is not there.
fn field_value(mut v: serde_json::Value, field: &str, path: &str) -> serde_json::Value {
    for part in field.split('.').filter(|s| !s.is_empty()) {
        let (name, index) = match part.split_once('[') {
            Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
            None => (part, None),
        };
        v = v.get(name).unwrap_or_else(|| panic!("{path}: no `{name}`")).clone();
        if let Some(i) = index {
            v = v.get(i).unwrap_or_else(|| panic!("{path}: no index {i}")).clone();
        }
    }
    v
}

/// A logged rig message decoded by its catalogue type, as its fields' JSON (the names message
/// paths use).
fn rig_message_as_json(m: &rig_recorder::read::Logged) -> Option<serde_json::Value> {
    use rig_contract::catalogue::{Message, Topic, TopicVisitor};
    struct AsJson<'a>(&'a rig_recorder::read::Logged);
    impl TopicVisitor for AsJson<'_> {
        type Output = serde_json::Value;
        fn visit<T: Message>(self, _: Topic<T>) -> serde_json::Value {
            let msg: T = rig_recorder::encode::decode(self.0).unwrap();
            serde_json::to_value(msg).unwrap()
        }
    }
    rig_contract::topic::visit(&m.topic, AsJson(m))
}

/// Issue 26: `kill -TERM` of the plant ended a 3 s run after 1.56 s with exit 0 and no word that it
/// was cut short.
#[test]
fn a_plant_a_sigterm_cut_short_fails_the_run_saying_how_far_it_got() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("term");
    let scenario = write_scenario(&dir, "default", "");
    let child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", scenario.to_str().unwrap(), "--duration", "3", "--out", dir.join("run").to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut victim = None;
    for _ in 0..200 {
        std::thread::sleep(std::time::Duration::from_millis(50));
        let scenario_arg = dir.join("run").join("scenario.toml").display().to_string();
        if let Some(pid) = pids_with(&["plant", "--run-id", &scenario_arg]).first().copied()
            && dir.join("run").join("run.mcap").exists()
        {
            std::thread::sleep(std::time::Duration::from_millis(700));
            victim = Some(pid);
            break;
        }
    }
    let pid = victim.expect("the plant process appeared");
    // SAFETY: signalling a process this test's rig started.
    unsafe { libc::kill(pid, libc::SIGTERM) };
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("plant ended by SIGTERM at ") && stderr.contains(" s of 3.00 s"), "{stderr}");
    let log = mcap(&dir.join("run"));
    let events: Vec<RunEvent> = rig_recorder::read_topic(&log, &topic::EVENTS).unwrap();
    assert!(
        events.iter().any(|e| e.kind == event_kind::PROCESS_EXIT && e.text().contains("plant ended by SIGTERM")),
        "{events:?}"
    );
}

#[test]
fn killed_attitude_trips_the_watchdog_and_fails_the_run_naming_it() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("kill");
    let scenario = write_scenario(&dir, "default", "[rig]\nwatchdog_ms = 100\n");
    let child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", scenario.to_str().unwrap(), "--duration", "20", "--out", dir.join("run").to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Find the attitude process once the run is going, and kill -9 it.
    let mut victim = None;
    for _ in 0..200 {
        std::thread::sleep(std::time::Duration::from_millis(50));
        let scenario_arg = dir.join("run").join("scenario.toml").display().to_string();
        if let Some(pid) = pids_with(&["attitude-ctl", "--run-id", &scenario_arg]).first().copied()
            && dir.join("run").join("run.mcap").exists()
        {
            std::thread::sleep(std::time::Duration::from_millis(700));
            victim = Some(pid);
            break;
        }
    }
    let pid = victim.expect("the attitude process appeared");
    // SAFETY: signalling a process this test's rig started.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("attitude-ctl exited: killed by SIGKILL"), "{stderr}");
    // The watchdog fired and is in the log; states after it carry the failsafe flag.
    let log = mcap(&dir.join("run"));
    let events: Vec<RunEvent> = rig_recorder::read_topic(&log, &topic::EVENTS).unwrap();
    assert!(
        events.iter().any(|e| e.kind == event_kind::WATCHDOG && e.text().contains("no rotor command")),
        "{events:?}"
    );
    assert!(events.iter().any(|e| e.kind == event_kind::PROCESS_EXIT && e.text().contains("attitude-ctl")));
    let states: Vec<PlantState> = rig_recorder::read_topic(&log, &topic::PLANT_STATE).unwrap();
    assert!(states.iter().any(|s| s.flags & state_flags::FAILSAFE != 0));
    // A run right after the killed one starts cleanly.
    let again = out_dir("after-kill");
    let out = rig(&["run", "--mode", "lockstep", "--duration", "0.5", "--out", again.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn a_process_with_an_unknown_run_id_fails_after_a_timeout() {
    let dir = out_dir("norun");
    let scenario = write_scenario(&dir, "default", "[rig]\nstartup_timeout_ms = 300\n");
    let out = rig(&["attitude-ctl", "--run-id", "nobody-started-this", "--scenario", scenario.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("no launcher started run `nobody-started-this`"), "{stderr}");
}

#[test]
fn two_concurrent_runs_exchange_no_data() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // Two lockstep runs of different scenarios at once: each must equal its own rig sim.
    let names = ["default", "ch7-csmc-light"];
    let dirs: Vec<PathBuf> = names.iter().map(|n| out_dir(&format!("concurrent-{n}"))).collect();
    let children: Vec<_> = names
        .iter()
        .zip(&dirs)
        .map(|(n, d)| {
            Command::new(env!("CARGO_BIN_EXE_rig"))
                .args([
                    "run",
                    scenario_path(n).to_str().unwrap(),
                    "--mode",
                    "lockstep",
                    "--duration",
                    "1.5",
                    "--out",
                    d.to_str().unwrap(),
                ])
                .output()
        })
        .collect();
    for ((n, d), out) in names.iter().zip(&dirs).zip(children) {
        let out = out.unwrap();
        assert!(out.status.success(), "{n}: {}", String::from_utf8_lossy(&out.stderr));
        let states: Vec<PlantState> = rig_recorder::read_topic(&mcap(d), &topic::PLANT_STATE).unwrap();
        let mut s = preset(n);
        s.duration_s = 1.5;
        let (rec, _, _) = fly(&s);
        let zero = |s: &mut PlantState| s.header.mono_time_ns = 0;
        assert_eq!(
            bits(&strip_mono(&states, zero)),
            bits(&strip_mono(&rec.states, zero)),
            "{n}: another run's data got in"
        );
    }
}

#[test]
fn a_nan_on_a_channel_never_reaches_the_plant_state() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("nan");
    let run_id = format!("nan-{}", std::process::id());
    let child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", "--duration", "3", "--run-id", &run_id, "--out", dir.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    while !dir.join("run.mcap").exists() {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(500));
    // A faulty attitude loop beside the real one, on the run's command and setpoint channels
    // (the catalogue lets the attitude loop publish both; the launcher may publish neither).
    let launcher = rig_runtime::bus::Bus::new(&run_id, Role::Launcher).unwrap();
    assert!(launcher.publisher(&topic::ROTOR_COMMAND).is_err());
    let bus = rig_runtime::bus::Bus::new(&run_id, Role::Attitude).unwrap();
    let commands = bus.publisher(&topic::ROTOR_COMMAND).unwrap();
    let setpoints = bus.publisher(&topic::ATTITUDE_SETPOINT).unwrap();
    for i in 0..300u64 {
        let mut c = RotorCommand { rotor_rpm: [5000.0; 4], ..Default::default() };
        c.header.seq = 1_000_000 + i;
        c.rotor_rpm[i as usize % 4] = f64::NAN;
        commands.publish(&c).unwrap();
        let sp = AttitudeSetpoint { euler_ref_rad: [f64::INFINITY, 0.0, 0.0], ..Default::default() };
        setpoints.publish(&sp).unwrap();
        std::thread::sleep(std::time::Duration::from_micros(700));
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let log = mcap(&dir);
    let states: Vec<PlantState> = rig_recorder::read_topic(&log, &topic::PLANT_STATE).unwrap();
    assert!(states.len() > 2000);
    assert!(
        states.iter().all(|s| s.position_m.iter().chain(&s.euler_rad).chain(&s.rotor_rpm).all(|v| v.is_finite())),
        "a NaN reached the plant"
    );
    let events: Vec<RunEvent> = rig_recorder::read_topic(&log, &topic::EVENTS).unwrap();
    let rejected = |role: Role| events.iter().any(|e| e.kind == event_kind::INPUT_REJECTED && e.role == role as u32);
    assert!(rejected(Role::Plant), "the plant did not report the rejected commands");
    assert!(states.iter().any(|s| s.flags & state_flags::INPUT_REJECTED != 0), "no state flags the rejection");
    assert!(rejected(Role::Attitude), "the attitude loop did not report the rejected setpoints");
    assert!(summary(&dir).divergence.is_none());
}

#[test]
fn refused_realtime_settings_warn_and_the_run_goes_on() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    if Command::new("setpriv").arg("--version").output().is_err() {
        eprintln!("skipped: setpriv (util-linux) is not installed");
        return;
    }
    let dir = out_dir("refused");
    // As root, drop CAP_SYS_NICE from the bounding set: SCHED_FIFO is refused (RLIMIT_RTPRIO 0).
    let out = Command::new("setpriv")
        .args(["--bounding-set=-sys_nice", "--inh-caps=-sys_nice", "--"])
        .arg(env!("CARGO_BIN_EXE_rig"))
        .args(["run", "--duration", "1", "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let is_root = unsafe { libc::geteuid() } == 0;
    if is_root {
        assert!(stderr.contains("SCHED_FIFO priority 80 was refused") && stderr.contains("CAP_SYS_NICE"), "{stderr}");
        let t = summary(&dir).timing.unwrap();
        assert!(t.realtime_settings["attitude-ctl"].starts_with("SCHED_OTHER"), "{:?}", t.realtime_settings);
        assert!(t.warnings.iter().any(|w| w.contains("refused")));
    }
}

#[test]
fn ctrl_c_stops_every_process_cleanly() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("sigint");
    let run_id = format!("sigint-{}", std::process::id());
    let child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", "--duration", "60", "--run-id", &run_id, "--out", dir.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The recorder creates its log before the other processes start, and the flight begins 0.4 s
    // to a few seconds later on a loaded 2-core VM: wait for flight data in the log (it flushes
    // each second), then leave some more flight to interrupt.
    let log = dir.join("run.mcap");
    let until = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while std::fs::metadata(&log).map_or(0, |m| m.len()) < 64 << 10 && std::time::Instant::now() < until {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(500));
    // SAFETY: signalling the launcher this test started.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", String::from_utf8_lossy(&out.stderr));
    // The recorder finished its files, and nothing of the run is left running.
    let flown = summary(&dir).duration_s;
    assert!(flown > 0.2 && flown < 60.0, "{flown} s flown");
    let left = pids_with(&["--run-id", &run_id]);
    assert!(left.is_empty(), "left running: {left:?}");
}

#[test]
fn a_4_khz_plant_is_decimated_for_a_data_triggered_attitude_loop() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = out_dir("4khz");
    let scenario = write_scenario(&dir, "default", "[rig]\nattitude_trigger = \"data\"\n");
    let src = std::fs::read_to_string(&scenario)
        .unwrap()
        .replace("step_ns = 100_000\nrate_hz = 1000", "step_ns = 50_000\nrate_hz = 4000");
    std::fs::write(&scenario, src).unwrap();
    let out = rig(&["run", scenario.to_str().unwrap(), "--duration", "2", "--out", dir.join("run").to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&dir.join("run"));
    let t = s.timing.unwrap();
    let plant = t.processes["plant"].cycles;
    let att = t.processes["attitude-ctl"].cycles;
    assert!(plant > 6000, "a 4 kHz plant over 2 s: {plant}");
    // Released by states that open its 1 ms periods, never at 4 kHz. Only the bound from above is
    // exact: a wake later than a plant period (250 us) finds a newer state that opens no period
    // and that period goes by (913 of 2,000 ran in one CI run beside the docs runner's flights).
    assert!(att <= 2001 && att > 200, "attitude cycles {att}");
    let timing: Vec<LoopTiming> =
        rig_recorder::read_topic(&mcap(&dir.join("run")), &topic::TIMING.of(Role::Attitude)).unwrap();
    assert!(timing.iter().all(|t| t.flags & timing_flags::DATA_TRIGGERED != 0));
    assert!(s.divergence.is_none());
}

#[test]
fn doctor_reports_what_the_machine_allows() {
    let out = rig(&["doctor"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    for line in [
        "cores:",
        "preemption:",
        "SCHED_FIFO priority 80:",
        "RT throttling:",
        "mlock limit:",
        "/dev/shm free:",
        "cpuidle driver:",
        "rig processes on this machine:",
    ] {
        assert!(text.contains(line), "missing `{line}` in:\n{text}");
    }
}

#[test]
fn schedule_replay_reproduces_a_realtime_run() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // A realtime run's states, then rig sim flying the schedule that run had.
    let dir = out_dir("replay");
    let out = rig(&["run", "--duration", "3", "--out", dir.join("rt").to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let log = dir.join("rt").join("run.mcap");
    let out = rig(&["sim", "--schedule-from", log.to_str().unwrap(), "--out", dir.join("replay").to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let recorded: Vec<PlantState> = rig_recorder::read_topic(&mcap(&dir.join("rt")), &topic::PLANT_STATE).unwrap();
    let replayed: Vec<PlantState> = rig_recorder::read_topic(&mcap(&dir.join("replay")), &topic::PLANT_STATE).unwrap();
    assert!(recorded.len() > 2500);
    assert_eq!(recorded.len(), replayed.len());
    // The realtime plant stepped on the same grid: states equal bit for bit but for the
    // CLOCK_MONOTONIC stamp.
    let zero = |s: &mut PlantState| s.header.mono_time_ns = 0;
    for (i, (a, b)) in strip_mono(&recorded, zero).iter().zip(strip_mono(&replayed, zero)).enumerate() {
        assert_eq!(bits(std::slice::from_ref(a)), bits(std::slice::from_ref(&b)), "state {i} differs:\n{a:?}\n{b:?}");
    }
    // And the summaries agree on every figure the flight makes (the outputs the realtime loops
    // computed on the final state, after the plant stopped, are in neither).
    let (rt, re) = (summary(&dir.join("rt")), summary(&dir.join("replay")));
    assert_eq!(rt.axes, re.axes);
    assert_eq!(rt.chattering, re.chattering);
    assert_eq!(rt.saturation, re.saturation);
    assert_eq!((rt.duration_s, rt.plant_steps), (re.duration_s, re.plant_steps));
}

#[test]
fn an_external_attitude_process_written_against_the_contract_flies_the_run() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // examples/external-attitude, built with the workspace into the same folder as rig.
    let ext = PathBuf::from(env!("CARGO_BIN_EXE_rig")).with_file_name("external-attitude");
    if !ext.exists() {
        eprintln!("SKIPPED: {} is not built (cargo test --workspace builds it)", ext.display());
        return;
    }
    use std::io::BufRead;
    let dir = out_dir("external");
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", "--external", "attitude", "--external-timeout", "30", "--duration", "3", "--out"])
        .arg(&dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The launcher says what to start: the run id and the scenario.
    let mut err = std::io::BufReader::new(launcher.stderr.take().unwrap());
    let mut line = String::new();
    let (run_id, scenario) = loop {
        line.clear();
        assert!(err.read_line(&mut line).unwrap() > 0, "the launcher ended without asking for the external process");
        if let Some(rest) = line.split("--run-id ").nth(1) {
            let mut it = rest.split(" --scenario ");
            break (it.next().unwrap().trim().to_string(), it.next().unwrap().trim().to_string());
        }
    };
    let ext_out = Command::new(&ext).args(["--run-id", &run_id, "--scenario", &scenario]).output().unwrap();
    assert!(ext_out.status.success(), "{}", String::from_utf8_lossy(&ext_out.stderr));
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut err, &mut rest).unwrap();
    let status = launcher.wait().unwrap();
    assert!(status.success(), "{rest}");
    // It flew: the step made within 0.2 m, its commands recorded and applied on the plant's grid.
    let s = summary(&dir);
    assert!(s.divergence.is_none());
    assert!((s.axes["x"].final_value - 0.5).abs() < 0.2, "x ends at {}", s.axes["x"].final_value);
    let t = s.timing.unwrap();
    assert!(t.sensor_to_actuator.count > 2000, "{:?}", t.sensor_to_actuator);
    assert_eq!(t.messages_lost_total, 0);
    let commands: Vec<RotorCommand> = rig_recorder::read_topic(&mcap(&dir), &topic::ROTOR_COMMAND).unwrap();
    assert!(commands.len() > 2500);
    // Nothing of the run is left.
    assert!(pids_with(&[&run_id]).is_empty());
}
