//! The plant's watchdog and failsafe: a stalled attitude loop (SIGSTOP) is caught in realtime and
//! the vehicle recovers with the failure reported; starved by injected drops, the watchdog engages
//! at the same step in `rig sim` and lockstep; `hold` and `cut` behave as before.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use rig_contract::msg::*;
use rig_contract::scenario::Scenario;
use rig_contract::topic;
use rig_metrics::Summary;

use crate::common::*;
use crate::rig::{ONE_RIG_AT_A_TIME, pids_with};

/// The default scenario with `extra` appended, written to `dir`.
fn scenario_file(dir: &Path, extra: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let src = std::fs::read_to_string(scenario_path("default")).unwrap();
    let path = dir.join("default.toml");
    std::fs::write(&path, format!("{src}\n{extra}")).unwrap();
    path
}

fn summary_of(dir: &Path) -> Summary {
    Summary::from_json(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json")).expect("a summary")
}

fn events_of(dir: &Path) -> Vec<(u32, u32, String)> {
    let log = std::fs::read(dir.join("run.mcap")).expect("run.mcap");
    let ev: Vec<RunEvent> = rig_recorder::read_topic(&log, &topic::EVENTS).unwrap();
    ev.iter().map(|e| (e.kind, e.level, e.text().into())).collect()
}

/// 300 ms of dropped attitude cycles from 2 s on: six times the default watchdog.
const STARVED: &str = "[noise.attitude.drop]\nfrom_s = 2.0\nuntil_s = 2.3\n";

fn starved(extra: &str) -> Scenario {
    let src = format!("{}\n{STARVED}\n{extra}", std::fs::read_to_string(scenario_path("default")).unwrap());
    let mut s = Scenario::from_toml(&src, "default, starved").unwrap_or_else(|e| panic!("{e}"));
    s.duration_s = 4.0;
    s
}

#[test]
fn a_stalled_attitude_loop_is_caught_the_vehicle_recovers_and_the_run_fails_by_default() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // GIVEN the default realtime run (default watchdog and failsafe), with and without the opt-out
    for (extra, code) in [("", 4), ("[rig]\nfailsafe_fails_run = false\n", 0)] {
        let dir = fresh_dir(&format!("failsafe-stop-{code}"));
        let scenario = scenario_file(&dir, extra);
        let run = dir.join("run");
        let child = Command::new(env!("CARGO_BIN_EXE_rig"))
            .args(["run", scenario.to_str().unwrap(), "--duration", "6", "--out", run.to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // WHEN attitude-ctl is stopped for 300 ms at about 2 s, while the step of 1 s settles (a
        // stall at ~1.2 s, in the step's manoeuvre, is caught too, but the worst-corner CSMC then
        // saturates after the takeover and can tumble: a limit of the law, see decision 0015)
        let scenario_arg = run.join("scenario.toml").display().to_string();
        let mut victim = None;
        for _ in 0..400 {
            std::thread::sleep(Duration::from_millis(25));
            if let Some(pid) = pids_with(&["attitude-ctl", "--run-id", &scenario_arg]).first().copied()
                && run.join("run.mcap").exists()
            {
                victim = Some(pid);
                break;
            }
        }
        let pid = victim.expect("the attitude process appeared");
        std::thread::sleep(Duration::from_millis(2500));
        // SAFETY: signalling a process this test's rig started.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(300));
        unsafe { libc::kill(pid, libc::SIGCONT) };
        let out = child.wait_with_output().unwrap();
        let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        // THEN the run ends with its verdict (4 by default, 0 with the opt-out), not diverged
        assert_eq!(out.status.code(), Some(code), "{extra}\n{stdout}\n{stderr}");
        let s = summary_of(&run);
        assert!(s.divergence.is_none(), "{:?}", s.divergence);
        let x = &s.axes["x"];
        assert!((x.final_value - 0.5).abs() < 0.1, "x ends at {}", x.final_value);
        // and the failure is reported: the summary's section, the events, the flagged states
        let f = s.failsafe.as_ref().expect("a failsafe section");
        assert!(f.engaged && f.engagements >= 1, "{f:?}");
        assert_eq!((f.mode.as_str(), f.watchdog_ms), ("recover", 50));
        assert!(f.longest_command_gap_s > 0.2 && f.total_s > 0.1, "{f:?}");
        if code == 4 {
            assert!(stdout.contains("FAIL") && stdout.contains("failsafe.engagements"), "{stdout}");
        }
        let events = events_of(&run);
        let has = |kind: u32, text: &str| events.iter().any(|(k, _, t)| *k == kind && t.contains(text));
        assert!(has(event_kind::WATCHDOG, "no rotor command for"), "{events:?}");
        assert!(has(event_kind::FAILSAFE, "failsafe engaged: recover"), "{events:?}");
        assert!(has(event_kind::WATCHDOG, "commands are back"), "{events:?}");
        // the attitude loop says what it did on resuming (the default miss policy catches up)
        assert!(has(event_kind::DEADLINE_MISS, "attitude loop woke"), "{events:?}");
        assert!(has(event_kind::DEADLINE_MISS, "runs them now"), "{events:?}");
        let log = std::fs::read(run.join("run.mcap")).unwrap();
        let states: Vec<PlantState> = rig_recorder::read_topic(&log, &topic::PLANT_STATE).unwrap();
        let flagged = states.iter().filter(|s| s.flags & state_flags::FAILSAFE != 0).count();
        assert!(flagged >= 100, "{flagged} states in failsafe");
        // the failsafe kept the vehicle near level through the stall
        let worst_tilt = states.iter().map(|s| s.euler_rad[0].abs().max(s.euler_rad[1].abs())).fold(0.0, f64::max);
        assert!(worst_tilt < 0.5, "tilt up to {worst_tilt} rad");
    }
}

#[test]
fn starved_by_dropped_cycles_the_watchdog_engages_at_the_same_step_in_sim_and_lockstep() {
    // GIVEN 300 ms of dropped attitude cycles in `rig sim`
    let s = starved("");
    let (rec, summary, outcome) = fly(&s);
    assert!(outcome.divergence.is_none(), "{:?}", outcome.divergence);
    // THEN the watchdog engages once, 50 ms after the last command took effect, and releases at
    // the first command after the drops; the states between carry the flag
    let flagged: Vec<u64> =
        rec.states.iter().filter(|st| st.flags & state_flags::FAILSAFE != 0).map(|st| st.header.sim_time_ns).collect();
    assert!(!flagged.is_empty());
    let first = *flagged.first().unwrap();
    let last = *flagged.last().unwrap();
    assert!((2_050_000_000..=2_052_000_000).contains(&first), "first flagged state at {first} ns");
    assert!((2_290_000_000..=2_301_000_000).contains(&last), "last flagged state at {last} ns");
    let f = summary.failsafe.as_ref().unwrap();
    assert_eq!(f.engagements, 1, "{f:?}");
    assert!((f.longest_command_gap_s - 0.3).abs() < 0.002, "{f:?}");
    let texts: Vec<String> = rec.events.iter().map(|e| e.text().to_string()).collect();
    assert!(texts.iter().any(|t| t.contains("no rotor command for 50 ms (the last 50.1 ms ago)")), "{texts:?}");
    assert!(texts.iter().any(|t| t.contains("commands are back")), "{texts:?}");
    // and the vehicle is kept level, then the step is made
    let tilt = rec
        .states
        .iter()
        .filter(|st| (2_000_000_000..2_400_000_000).contains(&st.header.sim_time_ns))
        .map(|st| st.euler_rad[0].abs().max(st.euler_rad[1].abs()))
        .fold(0.0, f64::max);
    assert!(tilt < 0.2, "tilt up to {tilt}");
    assert!((summary.axes["x"].final_value - 0.5).abs() < 0.1, "{:?}", summary.axes["x"]);

    // WHEN the same scenario flies in lockstep
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir("failsafe-lockstep");
    let file = scenario_file(&dir, STARVED);
    let run = dir.join("run");
    let out =
        rig(&["run", file.to_str().unwrap(), "--mode", "lockstep", "--duration", "4", "--out", run.to_str().unwrap()]);
    // THEN its states are the sim's bit for bit, and it fails its verdicts the same way
    assert_eq!(out.status.code(), Some(4), "{}", String::from_utf8_lossy(&out.stderr));
    let log = std::fs::read(run.join("run.mcap")).unwrap();
    let states: Vec<PlantState> = rig_recorder::read_topic(&log, &topic::PLANT_STATE).unwrap();
    let zero = |st: &PlantState| PlantState { header: Header { mono_time_ns: 0, ..st.header }, ..*st };
    let states: Vec<PlantState> = states.iter().map(zero).collect();
    assert_eq!(bits(&states), bits(&rec.states), "lockstep states differ from rig sim");
    assert_eq!(summary_of(&run).failsafe, summary.failsafe);
    let events = events_of(&run);
    assert!(
        events
            .iter()
            .any(|(k, _, t)| *k == event_kind::WATCHDOG
                && t.contains("no rotor command for 50 ms (the last 50.1 ms ago)"))
    );
}

#[test]
fn rig_sim_fails_its_verdicts_when_the_failsafe_engaged_unless_told_otherwise() {
    let dir = fresh_dir("failsafe-sim");
    for (extra, code) in [
        ("", 4),
        ("[rig]\nfailsafe_fails_run = false\n", 0),
        // A verdict of the user's own on the failsafe replaces the implicit one.
        ("[[verdicts]]\nmetric = \"failsafe.engagements\"\nmax = 1\n", 0),
        ("[[verdicts]]\nmetric = \"failsafe.longest_s\"\nmax = 0.1\n", 4),
    ] {
        let file = scenario_file(&dir, &format!("{STARVED}\n{extra}"));
        let out = rig(&["sim", file.to_str().unwrap(), "--duration", "3", "--out", dir.join("run").to_str().unwrap()]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(out.status.code(), Some(code), "{extra}\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        assert!(stdout.contains("failsafe `recover` ENGAGED 1 time(s)"), "{stdout}");
        let _ = std::fs::remove_dir_all(dir.join("run"));
    }
}

#[test]
fn hold_and_cut_apply_their_fixed_command_and_recover_flies_the_vehicle() {
    // GIVEN the starved scenario under each failsafe mode
    let hover = (9.81 / (4.0 * rig_contract::scenario::THRUST_COEFF)).sqrt(); // nominal mass, 1 kg
    for mode in ["hold", "cut", "recover"] {
        let s = starved(&format!("[rig]\nfailsafe = \"{mode}\"\n"));
        let (rec, summary, _) = fly(&s);
        let in_failsafe: Vec<&PlantState> =
            rec.states.iter().filter(|st| st.flags & state_flags::FAILSAFE != 0).skip(1).collect();
        assert!(in_failsafe.len() > 200, "{mode}: {} states", in_failsafe.len());
        let rpm = |st: &&PlantState| st.rotor_rpm;
        match mode {
            // THEN hold spins every rotor at the nominal hover speed, as before, cut stops them
            "hold" => assert!(in_failsafe.iter().map(rpm).all(|r| r.iter().all(|w| (w - hover).abs() < 1e-6))),
            "cut" => assert!(in_failsafe.iter().map(rpm).all(|r| r == [0.0; 4])),
            // and recover commands differential speeds (it levels against the 1.5 rad/s^2 bias)
            _ => assert!(in_failsafe.iter().map(rpm).any(|r| (r[0] - r[1]).abs() > 1.0)),
        }
        assert_eq!(summary.failsafe.as_ref().unwrap().mode, mode);
    }
}
