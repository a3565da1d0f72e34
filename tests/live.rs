//! The live view end to end (`rig run --live`): clients connected during a run, one offering
//! `foxglove.sdk.v1` (rig-live's own client) and one offering `foxglove.websocket.v1`
//! (`@foxglove/ws-protocol`'s `FoxgloveClient` under Node, as Lichtblick does), get the log's very
//! bytes on the topics they subscribed to and time messages that follow the run; a client
//! offering neither is refused saying what to offer; and the loops keep their timing. Timing is
//! only compared with a run without the view, with room for run-to-run noise on a loaded 2-core
//! VM. Nothing here decodes a payload: bytes equal to the log's decode as the log's do.

use std::collections::{BTreeMap, BTreeSet};
use std::io::BufRead;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use rig_live::client::{Event, LiveClient, LiveClientError};
use rig_metrics::Summary;
use rig_metrics::timing::TimingSummary;

use crate::common::*;
use crate::rig::ONE_RIG_AT_A_TIME;

const WATCHED: [&str; 2] = ["/plant/state", "/attitude/rotor_command"];

fn timing(dir: &Path) -> TimingSummary {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    Summary::from_json(&text).expect("a summary").timing.expect("timing")
}

/// How a channel was declared: message encoding, schema name, schema encoding, schema bytes.
type Declared = (String, String, String, Vec<u8>);

/// What one client saw of a live run.
#[derive(Default)]
struct Seen {
    /// The subprotocol the server chose for it.
    subprotocol: String,
    /// Each watched topic as advertised.
    advertised: BTreeMap<String, Declared>,
    /// Messages received: topic, log time, bytes.
    messages: Vec<(String, u64, Vec<u8>)>,
    /// Time messages received, in order.
    times: Vec<u64>,
}

/// What the clients saw of one live run.
struct Watched {
    /// rig-live's client, offering `foxglove.sdk.v1`.
    sdk: Seen,
    /// `@foxglove/ws-protocol`'s client, offering `foxglove.websocket.v1` (when asked for).
    websocket: Option<Seen>,
    /// What the server answered a client offering no subprotocol.
    refusal: String,
    stderr: String,
    success: bool,
}

/// The Node client (`tests/live-node`), installed from its lock file into a folder under
/// `target/` the first time: `@foxglove/ws-protocol` 0.8.0 and `ws` 8.18.3.
fn node_client() -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/live-node");
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("live-node");
    std::fs::create_dir_all(&dir).unwrap();
    let lock = std::fs::read(src.join("package-lock.json")).unwrap();
    let installed = std::fs::read(dir.join("package-lock.json")).ok() == Some(lock)
        && dir.join("node_modules/@foxglove/ws-protocol/package.json").exists();
    for f in ["package.json", "package-lock.json", "watch.js"] {
        std::fs::copy(src.join(f), dir.join(f)).unwrap();
    }
    if !installed {
        let out = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund", "--ignore-scripts"])
            .current_dir(&dir)
            .output()
            .expect("npm runs (Node 20 or later is needed)");
        assert!(out.status.success(), "npm ci in {}: {}", dir.display(), String::from_utf8_lossy(&out.stderr));
    }
    dir.join("watch.js")
}

/// Kills the child if the test fails before it ended.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex")).collect()
}

/// Starts the Node client on `addr`, watching [`WATCHED`]; a thread gathers what it prints.
fn watch_with_node(script: &Path, addr: SocketAddr) -> (Reaped, std::thread::JoinHandle<(Seen, Vec<String>)>) {
    let mut child = Command::new("node")
        .arg(script)
        .arg(format!("ws://{addr}"))
        .args(WATCHED)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("node runs");
    let stdout = child.stdout.take().unwrap();
    let gather = std::thread::spawn(move || {
        let mut seen = Seen::default();
        let mut notes = vec![];
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            let v: serde_json::Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}"));
            let s = |k: &str| v[k].as_str().unwrap_or_default().to_string();
            let ns = |k: &str| s(k).parse::<u64>().unwrap_or_else(|e| panic!("{k}: {e}: {line}"));
            match v["event"].as_str() {
                Some("open") => seen.subprotocol = s("protocol"),
                Some("advertise") if WATCHED.contains(&s("topic").as_str()) => {
                    let declared = (s("encoding"), s("schemaName"), s("schemaEncoding"), unhex(&s("schema")));
                    seen.advertised.insert(s("topic"), declared);
                }
                Some("message") => seen.messages.push((s("topic"), ns("logTime"), unhex(&s("data")))),
                Some("time") => seen.times.push(ns("time")),
                Some("error" | "status" | "close") => notes.push(line),
                _ => {}
            }
        }
        (seen, notes)
    });
    (Reaped(child), gather)
}

/// rig-live's client on `addr`: subscribes to [`WATCHED`] as they are advertised, reads until
/// the server closes at the run's end.
fn watch_with_sdk_client(addr: SocketAddr, notes: &mut Vec<String>) -> Seen {
    let mut seen = Seen::default();
    let mut client = LiveClient::connect(addr, Duration::from_millis(100)).expect("the live view accepts a client");
    seen.subprotocol = client.subprotocol().to_string();
    let mut subscribed = BTreeSet::new();
    let until = Instant::now() + Duration::from_secs(120);
    while Instant::now() < until {
        let event = match client.read() {
            Ok(e) => e,
            // The recorder ends with the run: whatever ended the connection, it is over.
            Err(e) => {
                notes.push(format!("(test client: {e})"));
                break;
            }
        };
        match event {
            Event::Advertise(channels) => {
                let ours: Vec<_> = channels.iter().filter(|c| WATCHED.contains(&c.topic.as_str())).collect();
                for c in &ours {
                    let declared =
                        (c.encoding.clone(), c.schema_name.clone(), c.schema_encoding.clone(), c.schema.clone());
                    seen.advertised.insert(c.topic.clone(), declared);
                    subscribed.insert(c.id);
                }
                client.subscribe(&ours.iter().map(|c| c.id).collect::<Vec<_>>()).unwrap();
            }
            Event::Message { channel, log_time_ns, payload } => {
                assert!(subscribed.contains(&channel), "a message of channel {channel}, never subscribed");
                let topic = client.channels()[&channel].topic.clone();
                seen.messages.push((topic, log_time_ns, payload));
            }
            Event::Time(t) => seen.times.push(t),
            Event::Closed => break,
            _ => {}
        }
    }
    seen
}

/// Runs `rig run ARGS --live 127.0.0.1:0`; on the address the recorder prints, a client offering
/// nothing is refused, then rig-live's client (and the Node one if `with_node`) watch until the
/// server closes at the run's end.
fn run_watched(args: &[&str], with_node: bool) -> Watched {
    // Installed before the run starts: a first install takes longer than a short run.
    let node_script = with_node.then(node_client);
    let child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(args)
        .args(["--live", "127.0.0.1:0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig runs");
    let mut child = Reaped(child);
    // Every stderr line, to find the address and to show on failure.
    let (tx, rx) = mpsc::channel::<String>();
    let stderr = child.0.stderr.take().unwrap();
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
    let addr = addr.unwrap_or_else(|| panic!("no live view address printed:\n{}", lines.join("\n")));
    let refusal = match LiveClient::connect_offering(addr, Duration::from_millis(100), &[]) {
        Err(e @ LiveClientError::Refused { .. }) => e.to_string(),
        Err(e) => panic!("a client offering no subprotocol: {e}"),
        Ok(_) => panic!("a client offering no subprotocol was served"),
    };
    let node = node_script.map(|script| watch_with_node(&script, addr));
    let sdk = watch_with_sdk_client(addr, &mut lines);
    let websocket = node.map(|(mut node, gather)| {
        let _ = node.0.wait();
        let (seen, notes) = gather.join().unwrap();
        lines.extend(notes.into_iter().map(|n| format!("(node client: {n})")));
        seen
    });
    let status = child.0.wait().expect("rig ends");
    reader.join().unwrap();
    lines.extend(rx.try_iter());
    Watched { sdk, websocket, refusal, stderr: lines.join("\n"), success: status.success() }
}

/// A topic in the log: each message's log time and bytes, and how its channel is declared.
struct Logged {
    messages: BTreeSet<(u64, Vec<u8>)>,
    declared: Declared,
}

fn logged(dir: &Path, topic: &str) -> Logged {
    let bytes = std::fs::read(dir.join("run.mcap")).expect("run.mcap");
    let mut messages = BTreeSet::new();
    let mut declared = None;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != topic {
            continue;
        }
        let s = m.channel.schema.as_ref().expect("a schema");
        declared = Some((m.channel.message_encoding.clone(), s.name.clone(), s.encoding.clone(), s.data.to_vec()));
        messages.insert((m.log_time, m.data.to_vec()));
    }
    Logged { messages, declared: declared.unwrap_or_else(|| panic!("no {topic} in the log")) }
}

/// The client got every watched topic advertised as the log declares it, at least `min` of
/// its messages each, every one the log's bytes at the log's time, and time messages that only
/// move forward, within the run's log times.
fn assert_saw_the_log(who: &str, seen: &Seen, dir: &Path, min: usize, stderr: &str) {
    let mut first_last = (u64::MAX, 0);
    for topic in WATCHED {
        let Logged { messages: log, declared } = logged(dir, topic);
        assert_eq!(seen.advertised.get(topic), Some(&declared), "{who}: {topic} is advertised as the log declares it");
        let got: Vec<_> = seen.messages.iter().filter(|(t, ..)| t == topic).collect();
        assert!(got.len() >= min, "{who}, {topic}: only {} live messages of {} logged\n{stderr}", got.len(), log.len());
        for (_, log_time, payload) in &got {
            assert!(
                log.contains(&(*log_time, payload.clone())),
                "{who}: a {topic} message at {log_time} is not the log's"
            );
        }
        let (lo, hi) = (log.first().unwrap().0, log.last().unwrap().0);
        first_last = (first_last.0.min(lo), first_last.1.max(hi));
    }
    assert!(seen.times.len() >= 10, "{who}: {} time messages\n{stderr}", seen.times.len());
    assert!(seen.times.windows(2).all(|w| w[0] < w[1]), "{who}: the clock went back");
    // The clock is the newest log time of any topic: within a second of the watched ones'.
    let run = first_last.0 - 1_000_000_000..=first_last.1 + 1_000_000_000;
    let outside = seen.times.iter().find(|t| !run.contains(*t));
    assert!(outside.is_none(), "{who}: time {outside:?} outside the run's log times {run:?}");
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
            "; live: {} offered, {} sent, {} lagged, {} dropped, {} unwatched, {} client(s), {}",
            l.offered, l.sent, l.lagged, l.dropped, l.unwatched, l.clients_seen, l.threads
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

    // WHEN the same run serves the live view to two clients subscribed to the state and the
    // commands, one per subprotocol
    let on = fresh_dir("live-on");
    let w = run_watched(&["run", "--duration", "3", "--out", on.to_str().unwrap()], true);
    assert!(w.success, "{}", w.stderr);
    let on_t = timing(&on);
    println!("{}\n{}", figures("without live", &off_t), figures("live + 2 clients", &on_t));

    // THEN a client offering no subprotocol was refused, told what to offer
    assert!(w.refusal.contains("HTTP 400") && w.refusal.contains("foxglove.websocket.v1"), "{}", w.refusal);
    // AND each client got both topics, each message the very bytes and log time of the log's
    assert_eq!(w.sdk.subprotocol, "foxglove.sdk.v1");
    assert_saw_the_log("the sdk.v1 client", &w.sdk, &on, 100, &w.stderr);
    let node = w.websocket.as_ref().expect("the Node client ran");
    assert_eq!(node.subprotocol, "foxglove.websocket.v1", "{}", w.stderr);
    assert_saw_the_log("@foxglove/ws-protocol's FoxgloveClient", node, &on, 100, &w.stderr);
    println!(
        "sdk.v1 client: {} messages, {} time messages; websocket.v1 client: {} messages, {} time messages",
        w.sdk.messages.len(),
        w.sdk.times.len(),
        node.messages.len(),
        node.times.len()
    );
    let live = on_t.live.clone().expect("live figures in the summary");
    assert_eq!(live.clients_seen, 2, "{live:?}");
    assert_eq!(live.clients_dropped, 0, "{live:?}");
    assert!(live.sent as usize >= w.sdk.messages.len().max(node.messages.len()), "{live:?}");
    assert_eq!(live.offered, live.unwatched + live.dropped + live.sent, "{live:?}");
    // Off the loops' core: the server's threads ran on the recorder's core (0) only.
    assert!(live.threads.contains("on core 0, SCHED_OTHER"), "{}", live.threads);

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
    let w =
        run_watched(&["run", scenario.to_str().unwrap(), "--duration", "5", "--out", out_dir.to_str().unwrap()], false);
    assert!(w.success, "{}", w.stderr);
    // THEN it got states and commands in sim-time order, though no file was written
    assert!(!out_dir.join("run.mcap").exists());
    let live = timing(&out_dir).live.expect("live figures");
    println!("lockstep, no log file: {} live messages received; {live:?}", w.sdk.messages.len());
    for topic in WATCHED {
        let times: Vec<u64> = w.sdk.messages.iter().filter(|(t, ..)| t == topic).map(|(_, t, _)| *t).collect();
        assert!(!times.is_empty(), "no {topic}\n{}", w.stderr);
        // Lockstep stamps run start + sim time: one step apart, never back.
        assert!(times.windows(2).all(|t| t[0] < t[1]), "{topic} in sim-time order");
    }
    assert!(!w.sdk.times.is_empty(), "time messages in lockstep too");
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

/// Issue 28: `/tf_static` is sent once, as the flight starts, so a client that joined later
/// never got it and the 3D view said "Missing transform from frame <rotor_1>" for every rotor.
/// A client that connects a second into the flight gets it now, naming the four rotor frames.
#[test]
fn a_late_live_client_gets_the_static_transforms() {
    let _one = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = fresh_dir("live-late");
    let child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["run", "--duration", "4", "--out", dir.join("run").to_str().unwrap(), "--live", "127.0.0.1:0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig runs");
    let mut child = Reaped(child);
    let mut lines = std::io::BufReader::new(child.0.stderr.take().unwrap()).lines().map_while(Result::ok);
    let addr: SocketAddr = lines
        .by_ref()
        .find_map(|l| l.split("live view: ws://").nth(1).and_then(|r| r.split(' ').next()?.parse().ok()))
        .expect("the live view's address");
    // Read the rest on a thread, so the run never blocks on a full pipe.
    let rest = std::thread::spawn(move || lines.collect::<Vec<_>>().join("\n"));
    // Late: once the flight has flown a while (the transforms went out as it started).
    let log = dir.join("run").join("run.mcap");
    let until = Instant::now() + Duration::from_secs(60);
    while std::fs::metadata(&log).map_or(0, |m| m.len()) < 64 << 10 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(500));
    let mut client = LiveClient::connect(addr, Duration::from_millis(100)).expect("the live view accepts a client");
    let mut static_id = None;
    let mut got = None;
    let until = Instant::now() + Duration::from_secs(20);
    while got.is_none() && Instant::now() < until {
        match client.read() {
            Ok(Event::Advertise(channels)) => {
                if let Some(c) = channels.iter().find(|c| c.topic == "/tf_static") {
                    static_id = Some(c.id);
                    client.subscribe(&[c.id]).unwrap();
                }
            }
            Ok(Event::Message { channel, payload, .. }) if Some(channel) == static_id => got = Some(payload),
            Ok(Event::Closed) | Err(_) => break,
            Ok(_) => {}
        }
    }
    client.close();
    let _ = child.0.wait();
    let stderr = rest.join().unwrap();
    let payload = got.unwrap_or_else(|| panic!("no /tf_static for a late client\n{stderr}"));
    // A foxglove.FrameTransforms in protobuf: the frame names travel as strings.
    let text = String::from_utf8_lossy(&payload);
    for rotor in ["rotor_1", "rotor_2", "rotor_3", "rotor_4"] {
        assert!(text.contains(rotor), "{rotor} not in /tf_static: {text:?}");
    }
}
