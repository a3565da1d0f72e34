//! The run log (`/log`) tells the run's story (issue 28.4): rotor saturation and deadline misses
//! as episodes with counts, injected faults, law and gain switches in words, the failsafe, each
//! once and never cut or dumped as Rust, read back from the recorded MCAP.

use std::path::{Path, PathBuf};

use rig_contract::msg::{RunEvent, event_kind};
use rig_contract::topic;
use rig_recorder::story::{LoggedLine, read_log};

use crate::common::{fresh_dir, rig, scenario_path};
use crate::rig::ONE_RIG_AT_A_TIME;

/// Scenario `name` with `extra` appended, written to `dir`.
fn scenario_with(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let src = std::fs::read_to_string(scenario_path(name)).unwrap();
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, format!("{src}\n{extra}")).unwrap();
    path
}

fn log_of(run: &Path) -> Vec<LoggedLine> {
    read_log(&std::fs::read(run.join("run.mcap")).expect("run.mcap")).unwrap_or_else(|e| panic!("{e}"))
}

/// The one line whose text starts with `start` (and holds `holds`); fails naming every line.
fn the_line<'a>(lines: &'a [LoggedLine], start: &str, holds: &str) -> &'a LoggedLine {
    let found: Vec<&LoggedLine> =
        lines.iter().filter(|l| l.text.starts_with(start) && l.text.contains(holds)).collect();
    assert_eq!(found.len(), 1, "one line starting `{start}` holding `{holds}`:\n{}", listing(lines));
    found[0]
}

/// The log's first time (ns): where the texts' seconds count from in a `rig sim` log.
fn start_of(lines: &[LoggedLine]) -> u64 {
    lines.iter().map(|l| l.time_ns).min().unwrap()
}

fn listing(lines: &[LoggedLine]) -> String {
    lines.iter().map(|l| format!("  {} [{}] {}", l.name, l.level, l.text)).collect::<Vec<_>>().join("\n")
}

/// No line twice, none cut (`…`), none a debug dump of a value.
fn reads_as_text(lines: &[LoggedLine]) {
    let all = listing(lines);
    for (i, l) in lines.iter().enumerate() {
        let dump = ["{ ", "Some(", "None", "[0", "[1", "[-", "\\n", "..."].iter().find(|d| l.text.contains(*d));
        assert!(dump.is_none(), "`{}` holds {dump:?}:\n{all}", l.text);
        assert!(!l.text.ends_with('…') && !l.text.trim().is_empty(), "`{}` is cut:\n{all}", l.text);
        let again = lines[i + 1..].iter().any(|m| m.name == l.name && m.text == l.text);
        assert!(!again, "`{}` appears twice:\n{all}", l.text);
    }
}

#[test]
fn a_sim_run_tells_saturation_switches_the_rotor_fault_and_the_failsafe_once_each() {
    // GIVEN the law-switch scenario (saturating through the step at 1 s, a gain change at 4 s, a
    // switch to PID at 7 s) with a rotor losing 10 % at 5 s and the attitude loop starved
    // (dropped cycles) for 300 ms from 8 s, so the watchdog's failsafe takes over
    let dir = fresh_dir("run-log-sim");
    let extra = "[[events]]\nat_s = 5.0\nrotor = { index = 2, efficiency = 0.9 }\n\n\
                 [noise.attitude.drop]\nfrom_s = 8.0\nuntil_s = 8.3\n\n[rig]\nfailsafe_fails_run = false\n";
    let scenario = scenario_with(&dir, "events-law-switch", extra);
    let run = dir.join("run");
    let out = rig(&["sim", scenario.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // THEN its log tells each, once
    let lines = log_of(&run);
    reads_as_text(&lines);
    let saturated = the_line(&lines, "1.000 s: rotors saturated for ", "at max)");
    assert_eq!(saturated.name, "attitude-ctl");
    // "for 1.24 s within 1.32 s": how long at a bound, within how long an episode
    let words: Vec<&str> = saturated.text.split_whitespace().collect();
    assert!(words[5].parse::<f64>().is_ok() && ["s", "ms"].contains(&words[6]), "{}", saturated.text);
    the_line(&lines, "4.000 s: controller: attitude.law.ch7.pitch.k1 -> 14.0; attitude.law.ch7.roll.k1 -> 14.0", "");
    the_line(&lines, "5.000 s: rotor 3 (index 2) at 90 % efficiency", "");
    the_line(&lines, "7.000 s: controller: attitude.law -> pid (", "kp -2.0 on pitch, roll and yaw) (blend 0.3 s)");
    // the watchdog's cause and the failsafe's action in one line
    the_line(&lines, "no rotor command for", "): failsafe engaged: recover: ");
    assert!(!lines.iter().any(|l| l.text.starts_with("failsafe engaged")), "told with its cause:\n{}", listing(&lines));
    the_line(&lines, "commands are back", "");
    // The plots' event timeline marks each event, labelled with its start as its line opens, at
    // its line's time (an episode's when it closed)
    let marks =
        rig_recorder::story::read_lines(&std::fs::read(run.join("run.mcap")).unwrap(), "/viewer/events").unwrap();
    let marks: Vec<(u64, &str)> =
        marks.iter().map(|m| ((m.time_ns - start_of(&lines)) / 1_000_000, m.text.as_str())).collect();
    for (ms, label) in [
        (None, "1.000 s saturation"),
        (Some(4000), "4.000 s controller switch"),
        (Some(5000), "5.000 s scenario event"),
        (Some(7000), "7.000 s controller switch"),
    ] {
        let at =
            marks.iter().find(|(_, m)| *m == label).unwrap_or_else(|| panic!("{label} among the marks {marks:?}")).0;
        assert!(ms.is_none_or(|ms| ms == at), "{label} at {at} ms");
        assert!(at >= label.split(' ').next().unwrap().parse::<f64>().unwrap() as u64 * 1000, "{label} at {at} ms");
    }
    assert_eq!(marks.iter().filter(|(_, m)| m.ends_with(" failsafe engaged")).count(), 1, "{marks:?}");
    // Every line is stamped in the run: its text's seconds are its episode's start, at or before it.
    let start_ns = lines.iter().map(|l| l.time_ns).min().unwrap();
    for l in &lines {
        if let Some((secs, _)) = l.text.split_once(" s: ")
            && let Ok(s) = secs.parse::<f64>()
        {
            assert!((s * 1e9) as u64 <= l.time_ns - start_ns + 1_000_000, "{} at {} ns", l.text, l.time_ns - start_ns);
        }
    }
}

#[test]
fn a_realtime_run_tells_injected_faults_and_the_deadline_misses_they_cause_as_episodes() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // GIVEN a realtime run whose attitude loop (1 ms period and deadline) computes 1.5 ms longer on
    // each of its 20 cycles from 1.00 s to 1.02 s: every one of them misses its deadline
    let dir = fresh_dir("run-log-realtime");
    let extra = "[noise.attitude.compute_delay]\ndelay = { fixed = { us = 1500 } }\nfrom_s = 1.0\nuntil_s = 1.02\n";
    let scenario = scenario_with(&dir, "default", extra);
    let run = dir.join("run");
    let out = rig(&["run", scenario.to_str().unwrap(), "--duration", "2", "--out", run.to_str().unwrap()]);
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let lines = log_of(&run);
    reads_as_text(&lines);
    // THEN one line tells the faults, another the misses of that episode, with their units
    let faults = the_line(&lines, "1.0", "attitude: faults injected on 20 cycles in ");
    assert!(faults.text.ends_with("(20 delayed by up to 1.5 ms)"), "{}", faults.text);
    // (the machine's own load may add misses, and start the episode a little before 1 s)
    let episode = |l: &&LoggedLine| {
        let (start, rest) = l.text.split_once(" s: attitude: ")?;
        let n: u64 = rest.split(' ').next()?.parse().ok()?;
        (rest.contains(" deadline misses in ") && start.parse::<f64>().ok()? <= 1.02).then_some(n)
    };
    let misses = lines.iter().find(|l| episode(l).is_some_and(|n| n >= 20));
    let misses =
        misses.unwrap_or_else(|| panic!("an attitude episode of 20 misses or more by 1.02 s:\n{}", listing(&lines)));
    assert!(misses.text.ends_with(" late; deadline 1.0 ms)"), "{}", misses.text);
    assert_eq!((misses.name.as_str(), misses.level), ("attitude-ctl", 3));
    // and the loop's own miss events are on /run/events, folded out of the log
    let events: Vec<RunEvent> =
        rig_recorder::read_topic(&std::fs::read(run.join("run.mcap")).unwrap(), &topic::EVENTS).unwrap();
    let own: Vec<&str> = events.iter().filter(|e| e.kind == event_kind::DEADLINE_MISS).map(|e| e.text()).collect();
    assert!(own.iter().any(|t| t.starts_with("attitude deadline missed")), "{own:?}");
    for t in own {
        assert!(!lines.iter().any(|l| l.text == t), "`{t}` is told by its episode:\n{}", listing(&lines));
    }
}
