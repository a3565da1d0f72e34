//! `rig run --remote attitude` and `rig join`: the attitude loop on a second "host", a network
//! namespace joined to the simulator's by a veth pair, made by the test itself (root). Where
//! namespaces cannot be made, each test says why and is skipped.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rig_contract::msg::*;
use rig_contract::topic;

use rig_machine::netns::Hosts;

use crate::common::*;
use crate::rig::ONE_RIG_AT_A_TIME;

/// The hosts, or why not (printed; the test then returns).
fn hosts(tag: &str) -> Option<Hosts> {
    match Hosts::make(tag, env!("CARGO_BIN_EXE_rig")) {
        Ok(h) => Some(h),
        Err(e) => {
            println!("SKIPPED: cannot make network namespaces here ({e}); needs root and iproute2");
            None
        }
    }
}

/// `name` (a shipped scenario whose duration is 10 or 20 s) with a `[remote]` section.
fn scenario(dir: &Path, h: &Hosts, name: &str, duration_s: f64, on_link_loss: &str) -> std::path::PathBuf {
    // Secrets are their owner's only (a looser one is refused, as ssh refuses keys).
    for (name, text) in
        [("peers.txt", "fc:wind-in-the-rotors\n"), ("password", "wind-in-the-rotors\n"), ("wrong", "guess\n")]
    {
        std::fs::write(dir.join(name), text).unwrap();
        std::fs::set_permissions(dir.join(name), std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    }
    let src = std::fs::read_to_string(scenario_path(name))
        .unwrap()
        .replace("duration_s = 10.0", &format!("duration_s = {duration_s}"))
        .replace("duration_s = 20.0", &format!("duration_s = {duration_s}"));
    let file = dir.join("scenario.toml");
    std::fs::write(
        &file,
        format!(
            "{src}\n[rig]\nwatchdog_ms = 200\nfailsafe_fails_run = false\n[remote]\nlisten = \"tcp/{}:7447\"\npeers_file = \"{}\"\non_link_loss = \"{on_link_loss}\"\njoin_timeout_s = 30\n",
            h.sim_ip(),
            dir.join("peers.txt").display()
        ),
    )
    .unwrap();
    file
}

fn start_run(h: &Hosts, file: &Path, dir: &Path, run_id: &str) -> Child {
    h.exec(
        &h.sim,
        &[
            "run",
            file.to_str().unwrap(),
            "--remote",
            "attitude",
            "--run-id",
            run_id,
            "--out",
            dir.join("run").to_str().unwrap(),
        ],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap()
}

fn join(h: &Hosts, run_id: &str, password: &Path, timeout_s: &str) -> Command {
    let mut c = h.exec(
        &h.fc,
        &[
            "join",
            "--run-id",
            run_id,
            "--connect",
            &format!("tcp/{}:7447", h.sim_ip()),
            "--user",
            "fc",
            "--password-file",
            password.to_str().unwrap(),
            "--timeout-s",
            timeout_s,
        ],
    );
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    c
}

fn events(dir: &Path) -> Vec<(u32, u32, String)> {
    let log = std::fs::read(dir.join("run").join("run.mcap")).unwrap();
    let ev: Vec<RunEvent> = rig_recorder::read_topic(&log, &topic::EVENTS).unwrap();
    ev.iter().map(|e| (e.kind, e.level, e.text().to_string())).collect()
}

fn wait_with_timeout(mut c: Child, limit: Duration) -> std::process::Output {
    let until = Instant::now() + limit;
    while c.try_wait().unwrap().is_none() {
        if Instant::now() > until {
            let _ = c.kill();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    c.wait_with_output().unwrap()
}

#[test]
fn the_attitude_loop_on_another_host_flies_and_a_cut_link_trips_the_watchdog() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(h) = hosts("a") else { return };
    let dir = fresh_dir("remote-a");
    // The nominal plant, the default `recover` failsafe while the link is down (the engagement is
    // reported, but this test is about the link: `failsafe_fails_run = false` above).
    let file = scenario(&dir, &h, "ch7-csmc-nominal", 14.0, "resume");
    let run = start_run(&h, &file, &dir, "remote-a");
    // A peer with the wrong password is refused: it never gets the run.
    let refused = join(&h, "remote-a", &dir.join("wrong"), "3").output().unwrap();
    let said = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && said.contains("no run remote-a answered"), "{said}");
    // The allowed peer joins and flies; once the step has settled (~7 s into the flight) the link
    // goes down for 1.2 s. (Cut while the vehicle manoeuvres, the command held until the 200 ms
    // watchdog spins it up, and it tumbles; that is the failsafe's limit, not the link's.)
    let fc = join(&h, "remote-a", &dir.join("password"), "20").spawn().unwrap();
    // Issue 26: a second authorized join mid-run was accepted, and the run lost 26,054 messages
    // and named no second joiner. It is refused now, told why, and named by the run.
    std::thread::sleep(Duration::from_secs(4));
    let t = Instant::now();
    let second = join(&h, "remote-a", &dir.join("password"), "5").output().unwrap();
    let said = String::from_utf8_lossy(&second.stderr);
    assert!(
        !second.status.success()
            && said.contains("run remote-a at tcp/")
            && said.contains("refused this join: the remote attitude-ctl of this run is taken: user fc on host ")
            && said.contains("already flies it (one joiner per role)"),
        "{said}"
    );
    println!("the second join was refused in {:.2} s", t.elapsed().as_secs_f64());
    std::thread::sleep(Duration::from_secs(4).saturating_sub(t.elapsed()));
    h.link(false);
    std::thread::sleep(Duration::from_millis(1200));
    h.link(true);
    let out = wait_with_timeout(run, Duration::from_secs(60));
    let fc = wait_with_timeout(fc, Duration::from_secs(20));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the run: {err}\nthe remote: {}", String::from_utf8_lossy(&fc.stderr));
    assert!(fc.status.success(), "{}", String::from_utf8_lossy(&fc.stderr));
    let summary: rig_metrics::Summary =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run").join("summary.json")).unwrap()).unwrap();
    assert!(summary.divergence.is_none());
    // It tracks: the step is flown and held once the link is back.
    let x = &summary.axes["x"];
    assert!((x.final_value - 0.5).abs() < 0.15, "x ends at {}", x.final_value);
    let link = summary.remote.as_ref().expect("the link's figures");
    println!(
        "remote attitude: x rms {:.3} m, rtt p50 {:.0} us p99 {:.0} us, one way ~{:.0} us, late {}, dropped {:?}, outages {:?}",
        x.rms_error,
        link.rtt_p50_us,
        link.rtt_p99_us,
        link.one_way_estimate_us,
        link.late_commands,
        link.dropped,
        link.outages
    );
    assert!(link.rtt_p50_us > 0.0 && link.pongs_received > 100);
    assert_eq!(link.refused_joins.len(), 1, "{:?}", link.refused_joins);
    assert!(
        link.refused_joins[0]
            .starts_with("refused a second rig join for the remote attitude-ctl from user fc on host "),
        "{:?}",
        link.refused_joins
    );
    let warnings = &summary.timing.as_ref().expect("the run's timing").warnings;
    assert!(warnings.iter().any(|w| w.contains("refused a second rig join")), "{warnings:?}");
    // The remote host's clock estimate is in the log: both namespaces read one CLOCK_MONOTONIC,
    // so the offset is within a round trip of zero.
    let log = std::fs::read(dir.join("run").join("run.mcap")).unwrap();
    let clock: Vec<ClockOffset> = rig_recorder::read_topic(&log, &topic::CLOCK_OFFSET).unwrap();
    assert!(clock.len() > 100, "{} clock estimates", clock.len());
    let last = clock.last().unwrap();
    assert!(last.samples > 0 && last.offset_ns.unsigned_abs() < 20_000_000, "{last:?}");
    assert!(clock.windows(2).all(|w| w[1].header.seq > w[0].header.seq), "sequence numbers go forward");
    assert_eq!(link.outages.len(), 1, "{:?}", link.outages);
    assert!((0.8..3.5).contains(&link.outages[0].1), "{:?}", link.outages);
    let ev = events(&dir);
    let has =
        |kind: u32, level: u32, text: &str| ev.iter().any(|(k, l, t)| *k == kind && *l == level && t.contains(text));
    assert!(has(event_kind::LINK, 3, "link to the remote attitude-ctl lost"), "{ev:?}");
    assert!(has(event_kind::LINK, 2, "refused a second rig join for the remote attitude-ctl"), "{ev:?}");
    assert!(has(event_kind::WATCHDOG, 3, "no rotor command for 200 ms"), "{ev:?}");
    assert!(has(event_kind::LINK, 1, "back after"), "{ev:?}");
    assert!(has(event_kind::WATCHDOG, 1, "commands are back"), "{ev:?}");
}

#[test]
fn a_lost_link_ends_the_run_when_the_scenario_says_so_and_keeps_the_log() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(h) = hosts("b") else { return };
    let dir = fresh_dir("remote-b");
    let file = scenario(&dir, &h, "default", 8.0, "end");
    let run = start_run(&h, &file, &dir, "remote-b");
    let fc = join(&h, "remote-b", &dir.join("password"), "20").spawn().unwrap();
    std::thread::sleep(Duration::from_secs(3));
    h.link(false);
    let out = wait_with_timeout(run, Duration::from_secs(40));
    h.link(true);
    let _ = wait_with_timeout(fc, Duration::from_secs(20));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "a configured end is reported as the bridge's failure: {err}");
    assert!(err.contains("on_link_loss = \"end\""), "{err}");
    // Everything recorded before the loss is in a complete log and summary.
    let summary: rig_metrics::Summary =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run").join("summary.json")).unwrap()).unwrap();
    assert!(summary.duration_s > 1.0 && summary.duration_s < 7.9, "flew {} s", summary.duration_s);
    let ev = events(&dir);
    assert!(ev.iter().any(|(k, l, t)| *k == event_kind::LINK && *l == 3 && t.contains("ending the run")), "{ev:?}");
}
