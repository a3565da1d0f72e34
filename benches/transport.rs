//! `cargo bench --bench transport`: event wake-up latency of the rig's own channel against a bare
//! iceoryx2 publisher/subscriber pair with an event service, cross-core (publisher on core 0,
//! subscriber on core 1, both SCHED_FIFO 80 when allowed), in interleaved blocks. Prints figures;
//! asserts nothing.
//!
//! Latency: CLOCK_MONOTONIC at the publisher just before `send` to the subscriber's wake from its
//! listener, carried in the payload.

use std::process::Command;
use std::time::Duration;

use rig_contract::msg::{Header, PlantState, Role};
use rig_machine::baseline::BareChannel;
use rig_runtime::bus::Bus;
use rig_runtime::clock::{Clock, Monotonic, monotonic_ns};
use rig_runtime::rt::{RtRequest, apply};

const MESSAGES: u64 = 3000;
const BLOCKS: usize = 6;
const PERIOD_NS: u64 = 1_000_000;

fn percentile(sorted: &[u64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize] as f64 / 1000.0
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn place(core: usize) {
    let r = apply(&RtRequest { core: Some(core), fifo_priority: Some(80), lock_memory: false, prefault_stack_kib: 0 });
    for w in r.warnings {
        eprintln!("transport bench: {w}");
    }
}

/// The subscriber side: prints the latencies of one block, one per line of `ns`.
fn subscriber(kind: &str, id: &str) {
    place(1);
    let mut lat = Vec::with_capacity(MESSAGES as usize);
    match kind {
        "rig" => {
            let bus = Bus::new(id, Role::Attitude).unwrap();
            let sub = bus.subscriber(&rig_contract::topic::PLANT_STATE, 16).unwrap();
            println!("ready");
            while (lat.len() as u64) < MESSAGES {
                if !sub.wait(Duration::from_secs(5)) {
                    break;
                }
                let now = monotonic_ns();
                let _ = sub.drain(|m| lat.push(now.saturating_sub(m.header.mono_time_ns)));
            }
        }
        _ => {
            let channel = BareChannel::open(id).unwrap();
            let sub = channel.subscriber().unwrap();
            println!("ready");
            while (lat.len() as u64) < MESSAGES {
                let Some(now) = sub.wait(Duration::from_secs(5)) else { break };
                sub.drain(|m| lat.push(now.saturating_sub(m.header.mono_time_ns)));
            }
        }
    }
    for l in lat {
        println!("{l}");
    }
}

/// One block: start the subscriber, publish at 1 kHz from core 0, collect its latencies.
fn block(kind: &str, n: usize) -> Vec<u64> {
    let id = format!("bench-{kind}-{}-{n}", std::process::id());
    let mut child = Command::new(std::env::current_exe().unwrap())
        .env("RIG_TRANSPORT_CHILD", format!("{kind}:{id}"))
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut lines = std::io::BufRead::lines(std::io::BufReader::new(stdout));
    let clock = Monotonic;
    let send: Box<dyn Fn(&PlantState)> = match kind {
        "rig" => {
            let bus = Bus::new(&id, Role::Plant).unwrap();
            let p = bus.publisher(&rig_contract::topic::PLANT_STATE).unwrap();
            Box::new(move |m: &PlantState| p.publish(m).unwrap())
        }
        _ => {
            let channel = BareChannel::open(&id).unwrap();
            let p = channel.publisher().unwrap();
            Box::new(move |m: &PlantState| {
                let _ = &channel;
                p.send(m).unwrap();
            })
        }
    };
    assert_eq!(lines.next().unwrap().unwrap(), "ready");
    std::thread::sleep(Duration::from_millis(100));
    let start = clock.now_ns() + 10_000_000;
    for seq in 0..MESSAGES {
        clock.sleep_until(start + seq * PERIOD_NS);
        let msg =
            PlantState { header: Header { seq, sim_time_ns: 0, mono_time_ns: monotonic_ns() }, ..Default::default() };
        send(&msg);
    }
    let mut lat: Vec<u64> = lines.map_while(Result::ok).filter_map(|l| l.parse().ok()).collect();
    let _ = child.wait();
    lat.sort_unstable();
    lat
}

fn main() {
    if let Ok(spec) = std::env::var("RIG_TRANSPORT_CHILD") {
        let (kind, id) = spec.split_once(':').unwrap();
        subscriber(kind, id);
        return;
    }
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    place(0);
    println!(
        "transport: {MESSAGES} messages at 1 kHz per block, publisher core 0, subscriber core 1, {BLOCKS} interleaved blocks each"
    );
    let mut p50 = [vec![], vec![]];
    let mut p99 = [vec![], vec![]];
    for n in 0..BLOCKS {
        for (i, kind) in ["bare", "rig"].iter().enumerate() {
            let lat = block(kind, n);
            let (a, b) = (percentile(&lat, 0.5), percentile(&lat, 0.99));
            println!(
                "  block {n} {kind:>4}: n={} p50 {a:.1} us  p99 {b:.1} us  max {:.1} us",
                lat.len(),
                *lat.last().unwrap() as f64 / 1000.0
            );
            p50[i].push(a);
            p99[i].push(b);
        }
    }
    let range = |v: &[f64]| (v.iter().cloned().fold(f64::MAX, f64::min), v.iter().cloned().fold(0.0, f64::max));
    for (i, kind) in ["bare iceoryx2", "rig channel"].iter().enumerate() {
        let (lo, hi) = range(&p50[i]);
        let (lo99, hi99) = range(&p99[i]);
        println!(
            "{kind:>14}: median of block p50 {:.1} us (range {lo:.1}-{hi:.1}), median of block p99 {:.1} us (range {lo99:.1}-{hi99:.1})",
            median(p50[i].clone()),
            median(p99[i].clone())
        );
    }
    println!(
        "ratio rig / bare: p50 {:.3}, p99 {:.3} (target <= 1.1)",
        median(p50[1].clone()) / median(p50[0].clone()),
        median(p99[1].clone()) / median(p99[0].clone())
    );
}
