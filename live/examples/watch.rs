//! A live client that subscribes to every channel a server advertises and counts what arrives,
//! until the server closes (the run ends). For checking a live view from a terminal:
//!
//! ```sh
//! cargo run --release -p rig-live --example watch -- 127.0.0.1:8765
//! ```
//!
//! It waits up to 60 s for the server to come up.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use rig_live::client::{Event, LiveClient};

fn main() -> ExitCode {
    let Some(addr) = std::env::args().nth(1).and_then(|a| a.parse::<SocketAddr>().ok()) else {
        eprintln!("usage: watch HOST:PORT (the address `rig run --live` printed)");
        return ExitCode::from(2);
    };
    let started = Instant::now();
    let mut client = loop {
        match LiveClient::connect(addr, Duration::from_millis(100)) {
            Ok(c) => break c,
            Err(_) if started.elapsed() < Duration::from_secs(60) => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => {
                eprintln!("watch: {e}");
                return ExitCode::from(1);
            }
        }
    };
    let connected = Instant::now();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut bytes = 0u64;
    loop {
        match client.read() {
            Ok(Event::Advertise(channels)) => {
                let ids: Vec<u64> = channels.iter().map(|c| c.id).collect();
                if let Err(e) = client.subscribe(&ids) {
                    eprintln!("watch: {e}");
                    break;
                }
            }
            Ok(Event::Message { channel, payload, .. }) => {
                let topic = client.channels().get(&channel).map_or("?", |c| c.topic.as_str());
                *counts.entry(topic.to_string()).or_default() += 1;
                bytes += payload.len() as u64;
            }
            Ok(Event::Closed) => break,
            Ok(_) => {}
            Err(e) => {
                eprintln!("watch: {e}");
                break;
            }
        }
    }
    let secs = connected.elapsed().as_secs_f64();
    let total: u64 = counts.values().sum();
    for (topic, n) in &counts {
        println!("{topic:<28} {n:>8}");
    }
    println!("{total} messages, {:.1} MB in {secs:.1} s ({:.0} messages/s)", bytes as f64 / 1e6, total as f64 / secs);
    ExitCode::SUCCESS
}
