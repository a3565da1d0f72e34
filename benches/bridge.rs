//! `cargo bench --bench bridge` (root, iproute2): the link between two hosts, made as network
//! namespaces joined by a veth pair. Prints figures, asserts nothing.
//!
//! - Round trip and one way of a rig channel through two bridges (iceoryx2 -> bridge -> Zenoh ->
//!   bridge -> iceoryx2 -> echo -> back), against a bare Zenoh put/subscribe echo over the same
//!   link, in alternating blocks of the same run: the ratio is the figure (target <= 1.2).
//!   One way is exact here: both namespaces read the same CLOCK_MONOTONIC.
//! - The default scenario with the attitude loop local, then remote (`rig run --remote`).
//!
//! The roles run as this binary under `ip netns exec` (`--role NAME ADDR`), the simulator host's
//! on core 0 and the other host's on core 1, as two computers would each have their own CPU.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rig_bridge::{Auth, Direction};
use rig_contract::msg::*;
use rig_contract::topic;
use rig_machine::netns::Hosts;
use rig_processes::bridge::{Forwarding, Side, open_session};
use rig_runtime::bus::{Bus, MAX_BUFFER};
use rig_runtime::clock::monotonic_ns;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

const MESSAGES: u64 = 1000;
const GAP: Duration = Duration::from_millis(2);

fn percentile(xs: &mut [f64], q: f64) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[((xs.len() - 1) as f64 * q).round() as usize]
}

/// `(round trips, one ways)` in us, printed as one JSON line by a pinging role.
fn report(rtt: &[f64], one_way: &[f64]) {
    println!("{}", serde_json::json!({ "rtt": rtt, "one_way": one_way }));
}

fn bare_echo(addr: &str) {
    let s = open_session(&[], &[addr.to_string()], &Auth::None).unwrap();
    let pong = s
        .declare_publisher("bench/pong")
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .unwrap();
    let _sub = s
        .declare_subscriber("bench/ping")
        .callback(move |sample| {
            let mut b = sample.payload().to_bytes().to_vec();
            // The echo's receive time, for the one-way figure.
            b[8..16].copy_from_slice(&monotonic_ns().to_ne_bytes());
            let _ = pong.put(b).wait();
        })
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_secs(30));
}

fn bare_ping(addr: &str) {
    let s = open_session(&[addr.to_string()], &[], &Auth::None).unwrap();
    let ping = s
        .declare_publisher("bench/ping")
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .unwrap();
    let sub = s.declare_subscriber("bench/pong").with(zenoh::handlers::RingChannel::new(64)).wait().unwrap();
    std::thread::sleep(Duration::from_secs(2));
    let (mut rtt, mut one) = (vec![], vec![]);
    // The payload of a PlantState: the same bytes the bridged channel carries.
    let size = std::mem::size_of::<PlantState>();
    for seq in 0..MESSAGES {
        let mut b = vec![0u8; size];
        b[..8].copy_from_slice(&seq.to_ne_bytes());
        let sent = monotonic_ns();
        b[16..24].copy_from_slice(&sent.to_ne_bytes());
        let _ = ping.put(b).wait();
        while let Ok(Some(r)) = sub.recv_timeout(Duration::from_millis(200)) {
            let r = r.payload().to_bytes();
            if u64::from_ne_bytes(r[..8].try_into().unwrap()) == seq {
                let now = monotonic_ns();
                rtt.push((now - sent) as f64 / 1e3);
                one.push(u64::from_ne_bytes(r[8..16].try_into().unwrap()).saturating_sub(sent) as f64 / 1e3);
                break;
            }
        }
        std::thread::sleep(GAP);
    }
    report(&rtt, &one);
}

fn topics() -> Vec<(String, Direction)> {
    vec![
        (topic::PLANT_STATE.to_string(), Direction::ToRemote),
        (topic::ROTOR_COMMAND.to_string(), Direction::FromRemote),
    ]
}

/// The echo of a rig channel: through the bridges (`addr` given), or iceoryx2 alone on one host.
fn bridged_echo(addr: Option<&str>) {
    let link = addr.map(|a| {
        let s = open_session(&[], &[a.to_string()], &Auth::None).unwrap();
        (Forwarding::start(Side::Remote, &topics(), "bench-fc", "bench", &s).unwrap(), s)
    });
    let bus = Bus::new(if addr.is_some() { "bench-fc" } else { "bench-ipc" }, Role::Attitude).unwrap();
    let states = bus.subscriber(&topic::PLANT_STATE, MAX_BUFFER).unwrap();
    let commands = bus.publisher(&topic::ROTOR_COMMAND).unwrap();
    let until = Instant::now() + Duration::from_secs(30);
    while Instant::now() < until {
        states.wait(Duration::from_millis(100));
        states
            .drain(|st| {
                let c = RotorCommand {
                    header: Header { seq: st.header.seq, sim_time_ns: 0, mono_time_ns: monotonic_ns() },
                    source_state_seq: st.header.seq,
                    source_state_mono_time_ns: st.header.mono_time_ns,
                    ..Default::default()
                };
                let _ = commands.publish(&c);
            })
            .unwrap();
    }
    if let Some((l, _)) = link {
        let _ = l.stop();
    }
}

fn bridged_ping(addr: Option<&str>) {
    let link = addr.map(|a| {
        let s = open_session(&[a.to_string()], &[], &Auth::None).unwrap();
        (Forwarding::start(Side::Simulator, &topics(), "bench-sim", "bench", &s).unwrap(), s)
    });
    let bus = Bus::new(if addr.is_some() { "bench-sim" } else { "bench-ipc" }, Role::Plant).unwrap();
    let states = bus.publisher(&topic::PLANT_STATE).unwrap();
    let commands = bus.subscriber(&topic::ROTOR_COMMAND, MAX_BUFFER).unwrap();
    std::thread::sleep(Duration::from_secs(2));
    let (mut rtt, mut one) = (vec![], vec![]);
    for seq in 0..MESSAGES {
        let sent = monotonic_ns();
        states
            .publish(&PlantState { header: Header { seq, sim_time_ns: 0, mono_time_ns: sent }, ..Default::default() })
            .unwrap();
        let until = Instant::now() + Duration::from_millis(200);
        let mut done = false;
        while !done && Instant::now() < until {
            commands.wait(Duration::from_millis(50));
            commands
                .drain(|c| {
                    if c.source_state_seq == seq {
                        rtt.push((monotonic_ns() - sent) as f64 / 1e3);
                        one.push(c.header.mono_time_ns.saturating_sub(sent) as f64 / 1e3);
                        done = true;
                    }
                })
                .unwrap();
        }
        std::thread::sleep(GAP);
    }
    if let Some((l, _)) = link {
        let _ = l.stop();
    }
    report(&rtt, &one);
}

/// One ping/echo pair, the echo in `fc`, the ping in `sim`: `(rtt, one way)` in us.
fn pair(h: &Hosts, kind: &str, port: u16) -> (Vec<f64>, Vec<f64>) {
    let addr = format!("tcp/{}:{port}", h.sim_ip());
    // Each "host" on its own core, as two computers would be; the iceoryx2-only echo runs on the
    // simulator host's core beside its ping (the hand-offs a bridged channel has at each end).
    let (echo_ns, echo_core) = if kind == "ipc" { (&h.sim, "0") } else { (&h.fc, "1") };
    let exe = std::env::current_exe().unwrap();
    let mut echo = Command::new("ip")
        .args([
            "netns",
            "exec",
            echo_ns,
            "taskset",
            "-c",
            echo_core,
            exe.to_str().unwrap(),
            "--role",
            &format!("{kind}-echo"),
            &addr,
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let out = Command::new("ip")
        .args([
            "netns",
            "exec",
            &h.sim,
            "taskset",
            "-c",
            "0",
            exe.to_str().unwrap(),
            "--role",
            &format!("{kind}-ping"),
            &addr,
        ])
        .output()
        .unwrap();
    let _ = echo.kill();
    let _ = echo.wait();
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or("{}")).unwrap_or_default();
    let get = |k: &str| v[k].as_array().map(|a| a.iter().filter_map(|x| x.as_f64()).collect()).unwrap_or_default();
    (get("rtt"), get("one_way"))
}

fn rig_run(h: &Hosts, remote: bool, dir: &std::path::Path) -> Option<serde_json::Value> {
    let id = if remote { "bench-remote" } else { "bench-local" };
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/default.toml")).unwrap();
    let file = dir.join(format!("{id}.toml"));
    // Beyond loopback the bridge needs a peers file, its owner's only.
    let (peers, password) = (dir.join("peers.txt"), dir.join("password"));
    for (p, text) in [(&peers, "bench:rotor-wash\n"), (&password, "rotor-wash\n")] {
        std::fs::write(p, text).unwrap();
        std::fs::set_permissions(p, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    }
    std::fs::write(
        &file,
        format!("{src}\n[remote]\nlisten = \"tcp/{}:7460\"\npeers_file = \"{}\"\n", h.sim_ip(), peers.display()),
    )
    .unwrap();
    let out = dir.join(id);
    let rig = env!("CARGO_BIN_EXE_rig");
    let mut args = vec![
        "netns",
        "exec",
        &h.sim,
        rig,
        "run",
        file.to_str().unwrap(),
        "--run-id",
        id,
        "--out",
        out.to_str().unwrap(),
    ];
    if remote {
        args.extend(["--remote", "attitude"]);
    }
    let run = Command::new("ip").args(&args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let join = remote.then(|| {
        std::thread::sleep(Duration::from_secs(2));
        Command::new("ip")
            .args([
                "netns",
                "exec",
                &h.fc,
                rig,
                "join",
                "--run-id",
                id,
                "--connect",
                &format!("tcp/{}:7460", h.sim_ip()),
                "--user",
                "bench",
                "--password-file",
                password.to_str().unwrap(),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    });
    let _ = run.wait_with_output();
    if let Some(j) = join {
        let _ = j.wait_with_output();
    }
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).ok()?).ok()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--role") {
        let addr = &args[i + 2];
        match args[i + 1].as_str() {
            "bare-echo" => bare_echo(addr),
            "bare-ping" => bare_ping(addr),
            "bridged-echo" => bridged_echo(Some(addr)),
            "bridged-ping" => bridged_ping(Some(addr)),
            "ipc-echo" => bridged_echo(None),
            "ipc-ping" => bridged_ping(None),
            other => panic!("no role {other}"),
        }
        return;
    }
    let exe = std::env::current_exe().unwrap();
    let h = match Hosts::make("bn", exe.to_str().unwrap()) {
        Ok(h) => h,
        Err(e) => {
            println!("SKIPPED: cannot make network namespaces ({e}): run as root with iproute2 (scripts/setup.sh)");
            return;
        }
    };
    println!(
        "two hosts: {} ({}) and {} ({}) over a veth pair; {MESSAGES} messages of {} bytes per block, one every {} ms",
        h.sim,
        h.sim_ip(),
        h.fc,
        h.fc_ip(),
        std::mem::size_of::<PlantState>(),
        GAP.as_millis()
    );
    let (mut bare, mut bridged, mut ipc) = ((vec![], vec![]), (vec![], vec![]), (vec![], vec![]));
    for round in 0..3u16 {
        for (kind, out, port) in [("bare", &mut bare, 7450), ("bridged", &mut bridged, 7453), ("ipc", &mut ipc, 7456)] {
            let (r, o) = pair(&h, kind, port + round);
            out.0.extend(r);
            out.1.extend(o);
        }
    }
    for (name, (rtt, one)) in [
        ("bare Zenoh put/subscribe", &mut bare),
        ("through two rig bridges", &mut bridged),
        ("iceoryx2 alone, one host (2 hand-offs)", &mut ipc),
    ] {
        if rtt.is_empty() {
            println!("  {name}: no samples");
            continue;
        }
        println!(
            "  {name}: round trip p50 {:.1} us p99 {:.1} us; one way p50 {:.1} us p99 {:.1} us (n = {})",
            percentile(rtt, 0.5),
            percentile(rtt, 0.99),
            percentile(one, 0.5),
            percentile(one, 0.99),
            rtt.len()
        );
    }
    if !bare.0.is_empty() && !bridged.0.is_empty() {
        println!(
            "  ratio bridged / bare: round trip p50 {:.2}, one way p50 {:.2} (target <= 1.2)",
            percentile(&mut bridged.0, 0.5) / percentile(&mut bare.0, 0.5),
            percentile(&mut bridged.1, 0.5) / percentile(&mut bare.1, 0.5)
        );
    }
    if !ipc.0.is_empty() && !bare.0.is_empty() && !bridged.0.is_empty() {
        // The bridged path is the bare one plus the iceoryx2 hand-offs at both ends (process to
        // bridge, bridge to process: two per direction, the iceoryx2-alone round trip's worth).
        let extra = percentile(&mut bridged.0, 0.5) - percentile(&mut bare.0, 0.5);
        println!(
            "  bridged - bare round trip p50: {extra:.1} us; the iceoryx2 hand-offs at both ends account for {:.1} us (2 x the one-host round trip)",
            2.0 * percentile(&mut ipc.0, 0.5)
        );
    }
    let dir = std::env::temp_dir().join(format!("rig-bench-bridge-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    println!("default scenario (10 s), attitude loop local vs remote over the veth link:");
    for remote in [false, true] {
        let Some(s) = rig_run(&h, remote, &dir) else {
            println!("  {}: the run left no summary", if remote { "remote" } else { "local" });
            continue;
        };
        let t = &s["timing"];
        println!(
            "  {:6}: x rms {:.4} m, saturation {:.2} %, sensor-to-actuator p50 {:.0} us p99 {:.0} us, attitude deadline misses {}{}",
            if remote { "remote" } else { "local" },
            s["axes"]["x"]["rms_error"].as_f64().unwrap_or(f64::NAN),
            100.0 * s["saturation"]["share"].as_f64().unwrap_or(f64::NAN),
            t["sensor_to_actuator"]["p50_us"].as_f64().unwrap_or(f64::NAN),
            t["sensor_to_actuator"]["p99_us"].as_f64().unwrap_or(f64::NAN),
            t["processes"]["attitude-ctl"]["deadline_misses"],
            if remote {
                format!(
                    "; link rtt p50 {:.0} us p99 {:.0} us, late commands {}",
                    s["remote"]["rtt_p50_us"].as_f64().unwrap_or(f64::NAN),
                    s["remote"]["rtt_p99_us"].as_f64().unwrap_or(f64::NAN),
                    s["remote"]["late_commands"]
                )
            } else {
                String::new()
            }
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
