//! The live view end to end (`rig run --live`): a client connected during a run gets the log's
//! very bytes on the topics it subscribed to, and the loops keep their timing. Timing is only
//! compared with a run without the view, with room for run-to-run noise on a loaded 2-core VM.

use std::collections::{BTreeMap, BTreeSet};
use std::io::BufRead;
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use rig_contract::msg::{PlantState, RotorCommand};
use rig_live::client::{Event, LiveClient};
use rig_metrics::Summary;
use rig_metrics::timing::TimingSummary;

use crate::common::*;
use crate::rig::ONE_RIG_AT_A_TIME;

const WATCHED: [&str; 2] = ["/plant/state", "/attitude/rotor_command"];

fn timing(dir: &Path) -> TimingSummary {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    Summary::from_json(&text).expect("a summary").timing.expect("timing")
}

/// What a client saw of one live run.
struct Watched {
    /// Schema name and text of each watched topic, as advertised.
    advertised: BTreeMap<String, (String, String)>,
    /// Messages received: topic, log time, bytes.
    messages: Vec<(String, u64, Vec<u8>)>,
    stderr: String,
    success: bool,
}

/// Runs `rig run ARGS --live 127.0.0.1:0`, connects to the address the recorder prints, subscribes
/// to [`WATCHED`] as they are advertised, and reads until the server closes at the run's end.
fn run_watched(args: &[&str]) -> Watched {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(args)
        .args(["--live", "127.0.0.1:0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig runs");
    // Every stderr line, to find the address and to show on failure.
    let (tx, rx) = mpsc::channel::<String>();
    let stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut lines = vec![];
    let until = Instant::now() + Duration::from_secs(60);
    let addr: Option<SocketAddr> = loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(line) => {
                let found = line.split("live view: ws://").nth(1).and_then(|r| r.split(' ').next()?.parse().ok());
                lines.push(line);
                if found.is_some() {
                    break found;
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => break None,
            Err(mpsc::RecvTimeoutError::Timeout) if Instant::now() > until => break None,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
        }
    };
    let mut advertised = BTreeMap::new();
    let mut messages = vec![];
    if let Some(addr) = addr {
        let mut client = LiveClient::connect(addr, Duration::from_millis(100)).expect("the live view accepts a client");
        let mut subscribed = BTreeSet::new();
        let until = Instant::now() + Duration::from_secs(120);
        while Instant::now() < until {
            let event = match client.read() {
                Ok(e) => e,
                // The recorder ends with the run: whatever ended the connection, it is over.
                Err(e) => {
                    lines.push(format!("(test client: {e})"));
                    break;
                }
            };
            match event {
                Event::Advertise(channels) => {
                    let ours: Vec<_> = channels.iter().filter(|c| WATCHED.contains(&c.topic.as_str())).collect();
                    for c in &ours {
                        advertised.insert(c.topic.clone(), (c.schema_name.clone(), c.schema.clone()));
                        subscribed.insert(c.id);
                    }
                    client.subscribe(&ours.iter().map(|c| c.id).collect::<Vec<_>>()).unwrap();
                }
                Event::Message { channel, log_time_ns, payload } => {
                    assert!(subscribed.contains(&channel), "a message of channel {channel}, never subscribed");
                    let topic = client.channels()[&channel].topic.clone();
                    messages.push((topic, log_time_ns, payload));
                }
                Event::Closed => break,
                _ => {}
            }
        }
    }
    let status = child.wait().expect("rig ends");
    reader.join().unwrap();
    lines.extend(rx.try_iter());
    Watched { advertised, messages, stderr: lines.join("\n"), success: status.success() }
}

/// A topic in the log: each message by its sequence (log time and bytes), and the schema's name
/// and text.
struct Logged {
    messages: BTreeMap<u64, (u64, Vec<u8>)>,
    schema: (String, String),
}

fn logged(dir: &Path, topic: &str) -> Logged {
    let bytes = std::fs::read(dir.join("run.mcap")).expect("run.mcap");
    let mut out = BTreeMap::new();
    let mut schema = None;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != topic {
            continue;
        }
        let s = m.channel.schema.as_ref().expect("a schema");
        schema = Some((s.name.clone(), String::from_utf8(s.data.to_vec()).unwrap()));
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        out.insert(v["header"]["seq"].as_u64().expect("header.seq"), (m.log_time, m.data.to_vec()));
    }
    Logged { messages: out, schema: schema.unwrap_or_else(|| panic!("no {topic} in the log")) }
}

fn miss_share(t: &TimingSummary) -> f64 {
    let a = &t.processes["attitude-ctl"];
    a.deadline_misses as f64 / a.cycles.max(1) as f64
}

fn figures(what: &str, t: &TimingSummary) -> String {
    let a = &t.processes["attitude-ctl"];
    let cpu = t.processes.get("recorder").map_or(0.0, |r| r.cpu_time_s);
    format!(
        "{what}: attitude wake p50 {:.1} us p99 {:.1} us, {} deadline misses in {} cycles ({:.2} %), recorder CPU {cpu:.3} s, {} messages lost{}",
        a.wake_latency.p50_us,
        a.wake_latency.p99_us,
        a.deadline_misses,
        a.cycles,
        100.0 * miss_share(t),
        t.messages_lost_total,
        t.live.as_ref().map_or(String::new(), |l| format!(
            "; live: {} offered, {} sent, {} dropped, {} unwatched, {} client(s), {}",
            l.offered, l.sent, l.dropped, l.unwatched, l.clients_seen, l.threads
        ))
    )
}

#[test]
fn a_live_client_gets_the_logs_bytes_while_the_loops_keep_their_timing() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // GIVEN a realtime run of 3 s without the live view, for the loops' timing
    let off = fresh_dir("live-off");
    let out = rig(&["run", "--duration", "3", "--out", off.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let off_t = timing(&off);
    assert!(off_t.live.is_none(), "no live figures without --live");

    // WHEN the same run serves the live view to a client subscribed to the state and the commands
    let on = fresh_dir("live-on");
    let w = run_watched(&["run", "--duration", "3", "--out", on.to_str().unwrap()]);
    assert!(w.success, "{}", w.stderr);
    let on_t = timing(&on);
    println!("{}\n{}", figures("without live", &off_t), figures("live + client", &on_t));

    // THEN the client got both topics, each message the very bytes and log time of the log's
    for topic in WATCHED {
        let Logged { messages: log, schema } = logged(&on, topic);
        assert_eq!(w.advertised.get(topic), Some(&schema), "{topic} is advertised with the log's schema");
        let got: Vec<_> = w.messages.iter().filter(|(t, ..)| t == topic).collect();
        assert!(got.len() >= 100, "{topic}: only {} live messages of {} logged\n{}", got.len(), log.len(), w.stderr);
        for (_, log_time, payload) in &got {
            let v: serde_json::Value = serde_json::from_slice(payload).expect("JSON");
            let seq = v["header"]["seq"].as_u64().expect("header.seq");
            assert_eq!(log.get(&seq), Some(&(*log_time, payload.clone())), "{topic} #{seq} differs from the log");
        }
        // And it decodes as the message it is.
        let (_, _, first) = got[0];
        let decoded = match topic {
            "/plant/state" => serde_json::from_slice::<PlantState>(first).map(|_| ()),
            _ => serde_json::from_slice::<RotorCommand>(first).map(|_| ()),
        };
        assert!(decoded.is_ok(), "{topic}: {decoded:?}");
    }
    let live = on_t.live.clone().expect("live figures in the summary");
    assert_eq!(live.clients_seen, 1);
    assert!(live.sent as usize >= w.messages.len(), "{live:?}");
    assert_eq!(live.offered, live.unwatched + live.dropped + live.sent, "{live:?}");
    // Off the loops' core: the server's threads ran on the recorder's core (0) only.
    assert!(live.threads.contains("on cores [0], SCHED_OTHER"), "{}", live.threads);

    // AND the recorder lost nothing, and the attitude loop missed no more deadlines than noise
    assert_eq!(on_t.messages_lost_total, 0, "{:?}", on_t.messages_lost);
    let (a, b) = (miss_share(&off_t), miss_share(&on_t));
    assert!(
        b <= (3.0 * a).max(a + 0.02),
        "attitude deadline misses {:.2} % with live, {:.2} % without",
        100.0 * b,
        100.0 * a
    );
}

#[test]
fn lockstep_without_a_log_file_still_serves_the_live_view() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // GIVEN `[rig] log = false` in lockstep: no run.mcap
    let dir = fresh_dir("live-lockstep");
    let src = std::fs::read_to_string(scenario_path("default")).unwrap();
    let scenario = dir.join("nolog.toml");
    std::fs::write(&scenario, format!("{src}\n[rig]\nmode = \"lockstep\"\nlog = false\n")).unwrap();
    let out_dir = dir.join("run");
    // WHEN a client watches (5 s of sim time: over a second of wall time, ample to subscribe)
    let w = run_watched(&["run", scenario.to_str().unwrap(), "--duration", "5", "--out", out_dir.to_str().unwrap()]);
    assert!(w.success, "{}", w.stderr);
    // THEN it got states and commands of sim time, though no file was written
    assert!(!out_dir.join("run.mcap").exists());
    let live = timing(&out_dir).live.expect("live figures");
    println!("lockstep, no log file: {} live messages received; {live:?}", w.messages.len());
    for topic in WATCHED {
        assert!(w.messages.iter().any(|(t, ..)| t == topic), "no {topic}\n{}", w.stderr);
    }
    let states: Vec<PlantState> = w
        .messages
        .iter()
        .filter(|(t, ..)| t == "/plant/state")
        .map(|(_, _, p)| serde_json::from_slice(p).expect("a PlantState"))
        .collect();
    assert!(states.windows(2).all(|s| s[0].header.sim_time_ns < s[1].header.sim_time_ns), "in sim-time order");
    assert_eq!(live.clients_seen, 1);
    assert_eq!(live.offered, live.unwatched + live.dropped + live.sent, "{live:?}");
}

#[test]
fn a_taken_live_address_stops_the_run_before_it_starts_naming_it() {
    // Nothing is started: the launcher checks the address first (no rig lock needed).
    let held = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = held.local_addr().unwrap().to_string();
    let dir = fresh_dir("live-taken");
    let out = rig(&["run", "--duration", "1", "--live", &addr, "--out", dir.join("run").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(&addr) && err.contains("choose another port"), "{err}");
    assert!(!dir.join("run").exists(), "the run did not start");
}

#[test]
fn a_scenario_after_a_bare_live_flag_gets_a_hint() {
    let out = rig(&["run", "--live", "scenarios/default.toml"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("put the scenario first"), "{err}");
}
